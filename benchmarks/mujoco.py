"""Speed of a run with the slave in MuJoCo (``[slave] engine = "mujoco"``).

    python benchmarks/mujoco.py               # paper-fig3, 20 s at 1 kHz, 5 repeats
    python benchmarks/mujoco.py --repeats 5 --scenario paper-fig4
    python benchmarks/mujoco.py --scenario panda-wall   # a URDF slave (robots extra)

Prints, after a warm-up run (which compiles the loop once per machine), the best and the
median wall time of ``teledelay.simulate`` with the MuJoCo slave (the compiled loop ``run`` uses) and
with the builtin slave, in ms per simulated second and as a factor of real time; and the
reference Python loop of ``half.step`` calls with the MuJoCo slave, on a shorter run; and
the MuJoCo slave's compiled plant alone (its three calls per sample, no controller,
holding the start pose's gravity torque), over the scenario's samples.
The machine's load (``os.getloadavg``, as ``uptime`` prints it) is printed before and
after: other jobs sharing the cores slow every figure down.
"""

import argparse
import os
import statistics
import sys
import time
import warnings

# this file is named like the package it measures: keep its own folder (sys.path[0]
# when run as a script) from shadowing ``import mujoco``
_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or os.curdir) != _HERE]

import teledelay  # noqa: E402
from teledelay.devices import SimulatedArm  # noqa: E402
from teledelay.schedule import run_devices  # noqa: E402
import numba  # noqa: E402
import numpy as np  # noqa: E402

from teledelay.controllers.base import make_meas  # noqa: E402
from teledelay.plants import plant_advance, plant_command, plant_sense  # noqa: E402
from teledelay.plants.mujoco import make_mujoco_plant, mujoco_device  # noqa: E402
from teledelay.scenario import load_scenario  # noqa: E402
from teledelay.simulation import build_loop  # noqa: E402


def load():
    return "load average: " + ", ".join(f"{v:.2f}" for v in os.getloadavg())


def timed(fn, repeats):
    """Wall times of ``repeats`` calls of ``fn``: (whole call, the loop alone)."""
    whole, loop = [], []
    for _ in range(repeats):
        start = time.perf_counter()
        res = fn()
        whole.append(time.perf_counter() - start)
        if res is not None:
            loop.append(res.metrics["wall_time"])
    return whole, loop


def report(label, walls, simulated):
    best, median = min(walls), statistics.median(walls)
    print(f"{label:<40s} best {1000 * best / simulated:7.1f} ms per simulated s "
          f"({simulated / best:5.1f} x real time), median {1000 * median / simulated:7.1f} "
          f"({simulated / median:5.1f} x)")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="paper-fig3")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    warnings.simplefilter("ignore")
    mj = {"slave.engine": "mujoco"}
    sc = load_scenario(args.scenario, overrides=mj)
    duration, dt = sc["simulation"]["duration"], sc["simulation"]["dt"]
    print(f"{args.scenario}: {duration:g} s at {1 / dt:g} Hz, {sc['simulation']['substeps']} "
          f"substeps, controller {sc['controller']['name']}; {load()}")
    teledelay.simulate(args.scenario, overrides=mj)  # warm-up: compiles once per machine
    teledelay.simulate(args.scenario)
    whole, loop = timed(lambda: teledelay.simulate(args.scenario, overrides=mj), args.repeats)
    report("simulate, slave.engine = mujoco", whole, duration)
    report("  the loop alone (metrics wall_time)", loop, duration)
    whole, loop = timed(lambda: teledelay.simulate(args.scenario), args.repeats)
    report("simulate, slave.engine = builtin", whole, duration)
    report("  the loop alone (metrics wall_time)", loop, duration)
    short = min(duration, 2.0)
    sc_short = load_scenario(args.scenario, overrides={**mj, "simulation.duration": short})

    def python_loop():
        loop = build_loop(sc_short)
        run_devices(loop, SimulatedArm(loop, "master"), mujoco_device(loop))

    python_loop()
    report("the schedule run as Python on two devices, MuJoCo slave", timed(python_loop, args.repeats)[0], short)

    def plant_alone():
        loop = build_loop(sc)
        plant, device = make_mujoco_plant(loop)
        n, l = len(loop.setup.slave.q0), loop.setup.l
        # the torque that holds the start pose against gravity (MuJoCo's inverse dynamics)
        device.data.qacc[:] = 0.0
        device.mujoco.mj_inverse(device.model, device.data)
        tau = device.amap_inverse.T @ device.data.qfrc_inverse
        device.mujoco.mj_forward(device.model, device.data)
        start = time.perf_counter()
        _spin(plant, make_meas(n, l), np.zeros(l), np.zeros(l), tau, loop.setup.dt,
              loop.setup.n_steps)
        return time.perf_counter() - start

    plant_alone()  # compiles
    report("the MuJoCo slave's compiled plant alone", [plant_alone() for _ in range(args.repeats)],
           duration)
    print(load())


@numba.njit(cache=False)
def _spin(plant, meas, x, xd, tau, dt, n):
    """The plant's three calls per sample, ``n`` samples, under the torque ``tau``."""
    for k in range(n):
        plant_sense(plant, k * dt, meas, x, xd)
        plant_command(plant, tau, meas)
        plant_advance(plant, k * dt)


if __name__ == "__main__":
    main()

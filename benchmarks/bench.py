"""Speed of teledelay on this machine: run on demand, prints figures.

    python benchmarks/bench.py            # everything (about two minutes)
    python benchmarks/bench.py --quick    # fewer repeats

Reports
1. paper-fig4 (20 s at 1 kHz, 0.8 s each way, adaptive, 4 substeps): wall time and
   real-time factor, after warm-up;
2. cost per control sample of the adaptive loop at delays of 10 ms, 0.4 s, 2 s and 5 s
   each way, and the fixed controller's announced cost per sample against its measured
   one at 0.4, 2 and 5 s each way;
3. one ``step`` of each controller half called from Python: median and 99th percentile;
4. compile: a fresh process with an empty compile cache (the adaptive loop, then the
   other controllers'), then with a warm one; and a whole ``teledelay run paper-fig3``
   (``python -m teledelay.cli``) in a fresh process with a warm cache;
5. panda-wall (20 s at 1 kHz, two 7-joint Panda arms, adaptive): wall time and
   real-time factor, after warm-up (needs pinocchio, skipped without it);
6. cost per control sample against the number of joints n: paper-fig3 (n = 2),
   planar-3link (n = 3) and panda-wall (n = 7), adaptive and pd-damping.
"""

import argparse
import importlib.util
import os
import pathlib
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
import warnings

import numpy as np

import teledelay


def best_of(fn, repeats):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times), statistics.median(times)


def loop_wall(scenario, controller, overrides, repeats):
    """Wall time of the compiled loop alone (what metrics['wall_time'] measures)."""
    walls = []
    for _ in range(repeats):
        res = teledelay.simulate(scenario, controller=controller, overrides=overrides)
        walls.append(res.metrics["wall_time"])
    return min(walls), statistics.median(walls), res


def section(title):
    print(f"\n## {title}\n")


def run_fig4(repeats):
    section("paper-fig4: 20 s at dt = 1 ms, 0.8 s each way, adaptive, 4 substeps")
    teledelay.simulate("paper-fig4")  # warm up
    best, median, res = loop_wall("paper-fig4", "adaptive", None, repeats)
    total_best, total_median = best_of(lambda: teledelay.simulate("paper-fig4"), repeats)
    print("| measure | best | median |\n|---|---|---|")
    print(f"| loop wall time | {best * 1e3:.1f} ms | {median * 1e3:.1f} ms |")
    print(f"| real-time factor (loop) | {20.0 / best:.0f}x | {20.0 / median:.0f}x |")
    print(f"| simulate() including setup and metrics | {total_best * 1e3:.1f} ms | "
          f"{total_median * 1e3:.1f} ms |")
    for c in teledelay.controllers.CONTROLLERS:
        if c == "adaptive":
            continue
        teledelay.simulate("paper-fig4", controller=c)
        b, m, _ = loop_wall("paper-fig4", c, None, repeats)
        print(f"| loop wall time, {c} | {b * 1e3:.1f} ms | {m * 1e3:.1f} ms |")


def run_delays(repeats):
    section("cost per control sample against the delay (adaptive, paper-fig4 otherwise)")
    print("| delay each way | window d = d1 + d2 | per sample (best) | per sample (median) |")
    print("|---|---|---|---|")
    base = None
    for delay in (0.01, 0.4, 2.0, 5.0):
        over = {"delay.forward": delay, "delay.backward": delay}
        teledelay.simulate("paper-fig4", overrides={**over, "simulation.duration": 0.1})
        best, median, res = loop_wall("paper-fig4", "adaptive", over, repeats)
        n = res.metrics["samples"]
        d = res.metrics["forward_delay_steps"] + res.metrics["backward_delay_steps"]
        per = best / n * 1e6
        base = base or per
        print(f"| {delay:g} s | {d} | {per:.2f} us ({per / base:.2f}x) | {median / n * 1e6:.2f} us |")


def run_fixed_estimate(repeats):
    """The fixed controller's announced cost (``ControllerSpec.cost_per_sample``) against
    its measured loop: the note a long run prints before it starts quotes the former."""
    section("fixed: the announced cost per sample against the measured one (paper-fig3)")
    spec = teledelay.controllers.CONTROLLERS["fixed"]
    print("| delay each way | d = d1 + d2 | measured per sample (best) | announced | "
          "announced / measured |")
    print("|---|---|---|---|---|")
    for delay in (0.4, 2.0, 5.0):
        over = {"delay.forward": delay, "delay.backward": delay, "simulation.duration": 2.0}
        teledelay.simulate("paper-fig3", controller="fixed",
                           overrides={**over, "simulation.duration": 0.05})
        best, _, res = loop_wall("paper-fig3", "fixed", over, repeats)
        n = res.metrics["samples"]
        d = res.metrics["forward_delay_steps"] + res.metrics["backward_delay_steps"]
        measured = best / n
        announced = spec.cost_per_sample(d)
        print(f"| {delay:g} s | {d} | {measured * 1e6:.1f} us | {announced * 1e6:.1f} us | "
              f"{announced / measured:.2f} |")


def run_steps(n_calls):
    section("one step of a controller half, called from Python (paper-fig4)")
    print("| controller | half | median | 99th percentile |\n|---|---|---|---|")
    q0 = teledelay.TwoLinkArm().inverse_kinematics([-0.1, 0.25])
    z = np.zeros(2)
    for controller in teledelay.controllers.CONTROLLERS:
        master, slave = teledelay.controller_halves("paper-fig4", controller=controller)
        for half, other in ((master, slave), (slave, master)):
            meas = teledelay.Measurements(q0, z, z, z, other.rest_packet, -1)
            for _ in range(500):
                half.step(meas)
            ns = np.empty(n_calls)
            clock = time.perf_counter_ns
            for i in range(n_calls):
                t0 = clock()
                half.step(meas)
                ns[i] = clock() - t0
            print(f"| {controller} | {half.side} | {np.median(ns) / 1e3:.1f} us | "
                  f"{np.percentile(ns, 99) / 1e3:.1f} us |")


def fresh_process(code, env):
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", code], check=True, env=env, capture_output=True)
    return time.perf_counter() - t0


def run_compile():
    section("compilation and a fresh process")
    tmp = pathlib.Path(tempfile.mkdtemp(prefix="teledelay-bench-"))
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp / "cache"))
    one = ("import teledelay\n"
           "teledelay.simulate('paper-fig3', overrides={'simulation.duration': 0.01})\n")
    every = ("import teledelay\n"
             "for c in teledelay.controllers.CONTROLLERS:\n"
             "    teledelay.simulate('paper-fig3', controller=c, "
             "overrides={'simulation.duration': 0.01})\n")
    cold_one = fresh_process(one, env)
    cold_all = fresh_process(every, env)
    warm = fresh_process(every, env)
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "teledelay.cli", "run", "paper-fig3",
                    "--out", str(tmp / "run")], check=True, env=env, capture_output=True)
    cli = time.perf_counter() - t0
    print("| measure | wall |\n|---|---|")
    print(f"| fresh process, empty cache: import + compile the adaptive loop | {cold_one:.1f} s |")
    n_ctrl = len(teledelay.controllers.CONTROLLERS)
    print(f"| fresh process: compile the other {n_ctrl - 1} controllers' loops | "
          f"{cold_all:.1f} s |")
    print(f"| fresh process, warm cache: import + load all {n_ctrl} | {warm:.2f} s |")
    print(f"| `python -m teledelay.cli run paper-fig3` (20 s at 1 kHz, four files written), "
          f"warm cache | "
          f"{cli:.2f} s |")
    shutil.rmtree(tmp, ignore_errors=True)


def have_pinocchio():
    return importlib.util.find_spec("pinocchio") is not None


def run_panda(repeats):
    section("panda-wall: 20 s at dt = 1 ms, two 7-joint Panda arms, adaptive, 1 substep")
    if not have_pinocchio():
        print("skipped: pinocchio is not installed (pip install 'teledelay[robots]')")
        return
    teledelay.simulate("panda-wall", controller="adaptive")  # warm up (compiles)
    best, median, res = loop_wall("panda-wall", "adaptive", None, repeats)
    simulated = res.metrics["simulated_time"]
    print("| measure | best | median |\n|---|---|---|")
    print(f"| loop wall time | {best * 1e3:.1f} ms | {median * 1e3:.1f} ms |")
    print(f"| per simulated second | {best / simulated * 1e3:.1f} ms | "
          f"{median / simulated * 1e3:.1f} ms |")
    print(f"| real-time factor (loop) | {simulated / best:.0f}x | {simulated / median:.0f}x |")


JOINT_SCENARIOS = (("paper-fig3", False), ("planar-3link", True), ("panda-wall", True))


def run_joints(duration=5.0, repeats=3):
    section(f"per-sample cost against the number of joints ({duration:g} s simulated, "
            f"best of {repeats})")
    from teledelay.scenario.arms import task_dimension

    print("| scenario | joints n | task dim l | controller | µs/sample | x real time |")
    print("|---|---|---|---|---|---|")
    substeps = {}
    for scenario, needs_pinocchio in JOINT_SCENARIOS:
        if needs_pinocchio and not have_pinocchio():
            print(f"| {scenario} | | | | skipped: no pinocchio | |")
            continue
        over = {"simulation.duration": duration}
        for controller in ("adaptive", "pd-damping"):
            teledelay.simulate(scenario, controller=controller,
                               overrides={"simulation.duration": 0.1})  # warm up
            best, _, res = loop_wall(scenario, controller, over, repeats)
            n_joints = sum(1 for c in res.trace if c[:2] == "qm" and c[2:].isdigit())
            n_task = task_dimension(res.scenario["master"])
            per = best / res.metrics["samples"]
            print(f"| {scenario} | {n_joints} | {n_task} | {controller} | {per * 1e6:.2f} | "
                  f"{res.metrics['simulated_time'] / best:.0f}x |")
            substeps[scenario] = res.scenario["simulation"]["substeps"]
    print("\nRK4 substeps per 1 ms sample: "
          + ", ".join(f"{s} {k}" for s, k in substeps.items()))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    warnings.simplefilter("ignore")
    repeats = 3 if args.quick else 7
    print(f"# teledelay {teledelay.__version__} on {platform.machine()}, {os.cpu_count()} cores, "
          f"Python {platform.python_version()}, numpy {np.__version__}")
    run_fig4(repeats)
    run_delays(repeats)
    run_fixed_estimate(repeats)
    run_steps(5000 if args.quick else 20000)
    run_compile()
    run_panda(repeats)
    run_joints()


if __name__ == "__main__":
    main()

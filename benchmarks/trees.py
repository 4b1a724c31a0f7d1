"""Loop speed of two source trees, measured in interleaved rounds: prints figures.

    python benchmarks/trees.py BEFORE AFTER [--rounds 4] [--repeats 10] [CASE ...]

``BEFORE`` and ``AFTER`` are checkouts of the project (``git worktree add ../before
REV``). Each round runs one fresh process per tree, the order alternating from round to
round, so that a machine that speeds up or slows down during the measurement moves both
trees alike. A CASE is ``SCENARIO:CONTROLLER:DURATION`` (seconds simulated); each
process runs it once to load or compile its loop, then ``--repeats`` times, and reports
the best loop wall time (``metrics["wall_time"]``) per control sample, in µs. A CASE
``step:CONTROLLER:SIDE`` (``master`` or ``slave``) reports instead the median cost of one
``step`` of that half of paper-fig4 called from Python, in µs, over ``2000 repeats``
calls.

Each tree compiles into a compile cache of its own (``--cache``, default a folder per
tree under the system's temporary folder, kept between invocations): the first
invocation of a tree compiles its loops (minutes), later ones load them.

Per-sample figures on a 2-core machine vary by 10 % between rounds; only the ranges over
rounds compare, and a difference inside both ranges is not one.
"""

import argparse
import hashlib
import json
import os
import pathlib
import subprocess
import sys
import tempfile

DEFAULT_CASES = ["paper-fig4:adaptive:20", "paper-fig4:pd-damping:20",
                 "paper-fig4:position-force:20", "planar-3link:pd-damping:3"]

WORKER = r"""
import json, sys, time
import numpy as np
import teledelay


def step_cost(controller, side, calls):
    # the median cost of one step of a half called from Python, in µs (bench.py's way)
    q0 = teledelay.TwoLinkArm().inverse_kinematics([-0.1, 0.25])
    z = np.zeros(2)
    master, slave = teledelay.controller_halves("paper-fig4", controller=controller)
    half, other = (master, slave) if side == "master" else (slave, master)
    meas = teledelay.Measurements(q0, z, z, z, other.rest_packet, -1)
    for _ in range(500):
        half.step(meas)
    ns = np.empty(calls)
    for i in range(calls):
        t0 = time.perf_counter_ns()
        half.step(meas)
        ns[i] = time.perf_counter_ns() - t0
    return float(np.median(ns)) / 1e3


repeats = int(sys.argv[1])
out = {}
for case in sys.argv[2:]:
    scenario, controller, duration = case.split(":")
    if scenario == "step":
        out[case] = step_cost(controller, duration, 2000 * repeats)
        continue
    overrides = {"simulation.duration": float(duration)}
    samples = teledelay.simulate(scenario, controller=controller,
                                 overrides=overrides).trace["t"].shape[0]
    walls = [teledelay.simulate(scenario, controller=controller,
                                overrides=overrides).metrics["wall_time"]
             for _ in range(repeats)]
    out[case] = min(walls) / samples * 1e6
print(json.dumps(out))
"""


def _cache_for(tree, given):
    digest = hashlib.sha256(str(tree).encode()).hexdigest()[:12]
    return pathlib.Path(given or tempfile.gettempdir()) / f"teledelay-trees-{digest}"


def _run(tree, cache, repeats, cases):
    env = dict(os.environ, PYTHONPATH=str(tree), NUMBA_CACHE_DIR=str(cache))
    done = subprocess.run([sys.executable, "-c", WORKER, str(repeats), *cases], cwd=tree,
                          env=env, capture_output=True, text=True)
    if done.returncode != 0:
        tail = done.stderr.strip().splitlines()[-1:] or ["(no output)"]
        raise SystemExit(f"trees.py: the run in {tree} failed: {tail[0]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("before", type=pathlib.Path)
    parser.add_argument("after", type=pathlib.Path)
    parser.add_argument("cases", nargs="*", default=DEFAULT_CASES)
    parser.add_argument("--rounds", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--cache", help="folder for the two trees' compile caches")
    args = parser.parse_intermixed_args(argv)
    for tree in (args.before, args.after):
        if not (tree / "teledelay" / "__init__.py").is_file():
            parser.error(f"{tree}: not a checkout of teledelay (no teledelay/__init__.py)")
    for case in args.cases:
        if len(case.split(":")) != 3:
            parser.error(f"{case}: a case is SCENARIO:CONTROLLER:DURATION")
        if case.startswith("step:") and case.split(":")[2] not in ("master", "slave"):
            parser.error(f"{case}: a step case is step:CONTROLLER:master or :slave")
    if args.rounds < 1 or args.repeats < 1:
        parser.error("--rounds and --repeats must be at least 1")
    trees = {"before": args.before.resolve(), "after": args.after.resolve()}
    figures = {name: [] for name in trees}
    for r in range(args.rounds):
        order = list(trees) if r % 2 == 0 else list(trees)[::-1]
        for name in order:
            figures[name].append(_run(trees[name], _cache_for(trees[name], args.cache),
                                      args.repeats, args.cases))
        print(f"round {r + 1} of {args.rounds} done", file=sys.stderr)
    print(f"\nbest loop wall time per control sample (µs), {args.rounds} rounds, "
          f"best of {args.repeats} each (step: median µs per call)\n")
    print("| case | before | after |\n|---|---|---|")
    for case in args.cases:
        cells = []
        for name in trees:
            values = [round_[case] for round_ in figures[name]]
            cells.append(f"{min(values):.2f}–{max(values):.2f}")
        print(f"| {case} | {cells[0]} | {cells[1]} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())

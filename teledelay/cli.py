"""The ``teledelay`` command: ``list``, ``run``, ``reproduce``.

Exit status 0 on success (a run that went unstable is still a success of the
program: it says so, and ``metrics.json`` has ``"stable": false``); 2 for bad input,
with one line naming what is wrong.
"""

import argparse
import datetime
import pathlib
import sys

__all__ = ["main"]


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors and exit status 2."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message}\n")


def _timestamp():
    return datetime.datetime.now().strftime("%Y%m%d-%H%M%S")


def _check_out(path):
    from .keys import ScenarioError

    p = pathlib.Path(path)
    if p.exists() and not p.is_dir():
        raise ScenarioError(f"--out: {path} exists and is not a folder")
    return p


def _print_metrics(metrics, stream=None):
    stream = stream or sys.stdout
    keys = [k for k in metrics if k != "warnings"]
    width = max(len(k) for k in keys)
    for k in keys:
        v = metrics[k]
        if isinstance(v, float):
            text = f"{v:.6g}"
        elif v is None:
            text = "n/a"
        else:
            text = str(v)
        stream.write(f"{k:<{width}}  {text}\n")


def _cmd_list(args):
    from .controllers import CONTROLLERS
    from .scenario import BUILTINS, load_scenario

    print("scenarios:")
    for name in BUILTINS:
        print(f"  {name:<14} {load_scenario(name)['description']}")
    print("controllers:")
    for name, spec in CONTROLLERS.items():
        print(f"  {name:<14} {spec.description}")
    return 0



def _warn(results):
    for result in results:
        for note in result.warnings:
            print(f"teledelay: warning: {note}", file=sys.stderr)


def _cmd_run(args):
    from .batch import simulate_many
    from .result import write_run
    from .scenario import load_scenario

    scenario = load_scenario(args.scenario, controller=args.controller, overrides=args.set)
    out = _check_out(args.out or pathlib.Path("runs") / (
        f"{scenario['_label']}-{scenario['controller']['name']}-{_timestamp()}"))
    (result,) = simulate_many([{"scenario": scenario}])
    _warn([result])
    write_run(result, out)
    _print_metrics(result.metrics)
    print(f"wrote {out}/ (trace.csv, metrics.json, scenario.toml, plot.png)")
    return 0


def _cmd_reproduce(args):
    from .reproduce import STUDY, reproduce
    from .scenario import load_scenario

    for _, name, _ in STUDY:  # validate every override before anything is written
        load_scenario(name, overrides=args.set)
    out = _check_out(args.out or pathlib.Path("runs") / f"reproduce-{_timestamp()}")
    results = reproduce(out, overrides=args.set or None)
    _warn(results.values())
    print(f"wrote {out}/ (figure3.png, figure4.png, metrics.md, runs/)")
    return 0


def _cmd_compare(args):
    from .compare import compare
    from .controllers import CONTROLLERS
    from .keys import ScenarioError
    from .scenario import load_scenario

    names = [c.strip() for c in args.controllers.split(",") if c.strip()]
    if not names:
        raise ScenarioError("--controllers: give at least one controller")
    for name in names:
        if name not in CONTROLLERS:
            raise ScenarioError(f"--controllers: unknown controller \"{name}\" "
                                f"(known: {', '.join(CONTROLLERS)})")
    if len(set(names)) != len(names):
        raise ScenarioError("--controllers: a controller is named twice")
    scenario = None
    for name in names:  # validate every run before anything is written
        scenario = load_scenario(args.scenario, controller=name, overrides=args.set)
    out = _check_out(args.out or pathlib.Path("runs") / (
        f"compare-{scenario['_label']}-{_timestamp()}"))
    results = compare(args.scenario, names, out, overrides=args.set or None,
                      workers=args.workers)
    _warn(results)
    for r in results:
        m = r.metrics
        print(f"{r.controller:<15} stable={m['stable']!s:<5} settled={m['settled']!s:<5} "
              f"settling={m['settling_time'] if m['settling_time'] is None else round(m['settling_time'], 2)}")
    print(f"wrote {out}/ (compare.png, metrics.md, metrics.csv, "
          f"{', '.join(n + '/' for n in names)})")
    return 0


def build_parser():
    parser = _Parser(prog="teledelay",
                     description="Force-reflecting teleoperation under delay and model "
                                 "uncertainty (Abidi, Yildiz & Korpe 2016).")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    p = sub.add_parser("list", help="built-in scenarios and controllers")
    p.set_defaults(func=_cmd_list)
    p = sub.add_parser("run", help="one simulation")
    p.add_argument("scenario", help="built-in scenario name or TOML file")
    p.add_argument("--controller", help="controller to run instead of the scenario's")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override a scenario key (TOML value); repeatable")
    p.add_argument("--out", help="output folder (default runs/<scenario>-<controller>-<time>)")
    p.set_defaults(func=_cmd_run)
    p = sub.add_parser("reproduce", help="the paper's study: Figures 3 and 4 and a table")
    p.add_argument("--out", help="output folder (default runs/reproduce-<time>)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override a key in every run of the study; repeatable")
    p.set_defaults(func=_cmd_reproduce)
    p = sub.add_parser("compare", help="several controllers on one scenario, side by side")
    p.add_argument("scenario", help="built-in scenario name or TOML file")
    p.add_argument("--controllers", required=True, metavar="A,B,...",
                   help="comma-separated controller names")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override a key in every run; repeatable")
    p.add_argument("--out", help="output folder (default runs/compare-<scenario>-<time>)")
    p.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")
    p.set_defaults(func=_cmd_compare)
    return parser


def main(argv=None):
    from .keys import ScenarioError

    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except ScenarioError as exc:
        print(f"teledelay: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

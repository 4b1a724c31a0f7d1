"""The ``teledelay`` command: ``list``, ``run``, ``reproduce``, ``compare``, ``sweep``,
``plot-sweep``, ``animate``, ``analyze``, ``station``, ``live`` and ``console``.

Exit status 0 on success (a run that went unstable is still a success of the
program: it says so, and ``metrics.json`` has ``"stable": false``); 2 for bad input,
with one line naming what is wrong.
"""

import argparse
import datetime
import fcntl
import os
import pathlib
import sys

__all__ = ["main"]


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors and exit status 2."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message}\n")


def _timestamp():
    return datetime.datetime.now().strftime("%Y%m%d-%H%M%S")


def _given(out):
    """``--out`` as given: ``None`` when absent (then a default is chosen), else the text,
    which :func:`_check_out` refuses when empty."""
    if out is None:
        return None
    if out.strip() == "":
        from .keys import ScenarioError

        raise ScenarioError("--out: the output folder must not be empty")
    return out


def _check_out(path, files=None):
    from .result import RUN_FILES, check_output_folder

    return check_output_folder(path, RUN_FILES if files is None else files)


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
    """Lists from the files alone: a scenario is not resolved (resolving an arm from a
    URDF needs pinocchio), so ``list`` works on every install and marks what needs an
    extra, and whether that extra is installed here."""
    import tomllib

    from .controllers import CONTROLLERS
    from .extras import EXTRA_MODULES, importable, install_hint, scenario_extras
    from .scenario import BUILTINS
    from .sweep import BUILTIN_SWEEPS

    print("scenarios:")
    any_marked = False
    for name, path in BUILTINS.items():
        tables = tomllib.loads(path.read_text())
        marks = []
        for extra in scenario_extras(tables):
            any_marked = True
            there = importable(EXTRA_MODULES[extra])
            marks.append(f"[{extra}]" if there else f"[{extra}: not installed]")
        print(f"  {name:<16} {tables.get('description', '')}"
              + (f"  {' '.join(marks)}" if marks else ""))
    print("controllers:")
    for name, spec in CONTROLLERS.items():
        print(f"  {name:<16} {spec.description}")
    print("sweeps:")
    sweep_mark = "[sweep]" if importable(EXTRA_MODULES["sweep"]) else "[sweep: not installed]"
    for name, path in BUILTIN_SWEEPS.items():
        any_marked = True  # every sweep writes Parquet
        print(f"  {name:<16} {tomllib.loads(path.read_text()).get('description', '')}"
              f"  {sweep_mark}")
    if any_marked:
        print(f"[robots], [mujoco], [sweep]: needs that extra ({install_hint('EXTRA')})")
    return 0


def _note_slow(scenarios):
    from .simulation import slow_run_note

    for sc in scenarios:
        note = slow_run_note(sc)
        if note is not None:
            print(f"teledelay: note: {note}", file=sys.stderr, flush=True)


def _warn(results):
    for result in results:
        for note in result.warnings:
            print(f"teledelay: warning: {note}", file=sys.stderr)


def _cmd_run(args):
    from .batch import simulate_many
    from .plot_process import Plotter
    from .result import write_run
    from .scenario import load_scenario, scenario_label

    with Plotter() as plotter:  # matplotlib loads in a second process meanwhile
        scenario = load_scenario(args.scenario, controller=args.controller,
                                 overrides=args.set)
        _note_slow([scenario])
        out = _check_out(_given(args.out) or pathlib.Path("runs") / (
            f"{scenario_label(scenario)}-{scenario['controller']['name']}-{_timestamp()}"))
        (result,) = simulate_many([{"scenario": scenario}])
        _warn([result])
        write_run(result, out, plotter=plotter)
    _print_metrics(result.metrics)
    print(f"wrote {out}/ (trace.csv, metrics.json, scenario.toml, plot.png)")
    return 0


def _cmd_reproduce(args):
    from .keys import ScenarioError
    from .reproduce import COMPARED, PROPOSED, STUDY, reproduce
    from .scenario import load_scenario, parse_assignment

    for _, name, _ in STUDY:  # validate every override before anything is written
        load_scenario(name, overrides=args.set)
    if any(parse_assignment(a)[0] == "controller.name" for a in args.set):
        raise ScenarioError("controller.name: reproduce runs the paper's study, adaptive "
                            "against pd-damping; use teledelay compare for other controllers")
    from .result import RUN_FILES

    out = _check_out(_given(args.out) or pathlib.Path("runs") / f"reproduce-{_timestamp()}",
                     ["figure3.png", "figure4.png", "metrics.md"]
                     + [f"runs/{scenario}-{c}/{f}" for _, scenario, _ in STUDY
                        for c in (PROPOSED, COMPARED) for f in RUN_FILES])
    results = reproduce(out, overrides=args.set or None)
    _warn(results.values())
    print(f"wrote {out}/ (figure3.png, figure4.png, metrics.md, runs/)")
    return 0


def _cmd_compare(args):
    from .compare import compare
    from .controllers import check_controller_names
    from .keys import ScenarioError
    from .scenario import load_scenario, scenario_label

    names = check_controller_names(
        [c.strip() for c in args.controllers.split(",") if c.strip()], "--controllers")
    if args.workers < 1:
        raise ScenarioError("--workers: must be at least 1")
    scenarios = [load_scenario(args.scenario, controller=name, overrides=args.set)
                 for name in names]  # every run validated before anything is written
    scenario = scenarios[0]
    _note_slow(scenarios)
    from .result import RUN_FILES

    out = _check_out(_given(args.out) or pathlib.Path("runs") / (
        f"compare-{scenario_label(scenario)}-{_timestamp()}"),
        ["compare.png", "metrics.md", "metrics.csv"] + [f"{n}/{f}" for n in names
                                                         for f in RUN_FILES])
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


def _need_pyarrow():
    from .extras import importable, install_hint
    from .keys import ScenarioError

    if not importable("pyarrow"):
        raise ScenarioError(f"sweeps write Parquet and need pyarrow: {install_hint('sweep')}")


def _cmd_sweep(args):
    from .keys import ScenarioError
    from .sweep import load_spec, run_sweep

    _need_pyarrow()
    spec = load_spec(args.spec)
    if args.workers is not None and args.workers < 1:
        raise ScenarioError("--workers: must be at least 1")
    out = _check_out(args.out, ["results.parquet", "sweep.toml", "base-scenario.toml",
                                ".sweep/journal.jsonl", ".sweep/spec.toml", ".sweep/lock"])
    summary = run_sweep(spec, out, workers=args.workers, scheduler=args.scheduler,
                        retry_failed=args.retry_failed)
    deaths = summary.get("worker_deaths", 0)
    print(f"sweep: {summary['runs']} runs in {out}/results.parquet ({summary['ran']} run now, "
          f"{summary['skipped']} skipped; {summary['unstable']} unstable, "
          f"{summary['failed']} failed"
          + (f"; {deaths} worker deaths, their runs restarted" if deaths else "") + ")")
    return 0


def _cmd_plot_sweep(args):
    from .sweep_plots import plot_sweep

    _need_pyarrow()
    keys = [k.strip() for k in args.keys.split(",")] if args.keys is not None else None
    for path in plot_sweep(args.folder, metric=args.metric, keys=keys):
        print(f"wrote {path}")
    return 0


def _cmd_animate(args):
    from .animate import animate_run

    path, frames, speed = animate_run(args.run_dir, out=args.out, fps=args.fps,
                                      progress=sys.stderr)
    pace = "" if abs(speed - 1) < 1e-9 else f", {speed:.3g}x real time"
    print(f"wrote {path} ({frames} frames at {args.fps:g} per second{pace})")
    return 0


def _live_seconds(value, what, low=0.0):
    """A finite number of seconds above ``low`` for a live option, or ScenarioError."""
    import math

    from .keys import ScenarioError

    if value is None:
        return None
    try:
        v = float(value)
    except ValueError:
        raise ScenarioError(f"{what}: expected a number of seconds, got {value!r}") from None
    if not math.isfinite(v) or v <= low:
        raise ScenarioError(f"{what}: must be a finite number of seconds above {low:g}, "
                            f"got {value!r}")
    return v


def _live_watchdog(args, scenario):
    """``--watchdog``, else the scenario's ``live.watchdog`` when it has one, else the
    default (s beyond the expected delay)."""
    from .live import DEFAULT_WATCHDOG

    given = _live_seconds(args.watchdog, "--watchdog")
    if given is not None:
        return given
    section = scenario.get("live") if hasattr(scenario, "get") else None
    if isinstance(section, dict) and section.get("watchdog") is not None:
        return float(section["watchdog"])
    return DEFAULT_WATCHDOG


def _check_fd(flag, fd, mode):
    """Refuse, in one line, a file descriptor that is not open for ``mode``."""
    if fd is None:
        return
    from .keys import ScenarioError

    try:
        flags = fcntl.fcntl(fd, fcntl.F_GETFL)
    except (OSError, OverflowError, ValueError):
        raise ScenarioError(f"{flag}: {fd} is not an open file descriptor") from None
    if flags & os.O_ACCMODE not in (mode, os.O_RDWR):
        what = "reading" if mode == os.O_RDONLY else "writing"
        raise ScenarioError(f"{flag}: {fd} is not open for {what}")


def _stop_with_parent():
    """SIGTERM to this process when its parent ends (Linux; elsewhere nothing): a
    station its console started stops cleanly, and writes, if the console dies."""
    import signal

    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGTERM))  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    if os.getppid() == 1:  # the parent ended before the request: as if it had just now
        os.kill(os.getpid(), signal.SIGTERM)


def _cmd_station(args):
    from .keys import ScenarioError
    from .live import STATION_FILES
    from .live.guard import Interrupted, StopFlag
    from .live.wire import parse_address
    from .scenario import load_scenario, scenario_label

    stop = StopFlag().install()  # from here on Ctrl-C stops the loop cleanly
    from .live.loopback import STOP_WITH_PARENT

    if os.environ.get(STOP_WITH_PARENT) == "1":
        _stop_with_parent()
    try:
        listen = parse_address(args.listen, "--listen")
        peer = parse_address(args.peer, "--peer")
    except ValueError as exc:
        raise ScenarioError(str(exc)) from None
    import socket

    families = {}
    for what, (host, port) in (("--listen", listen), ("--peer", peer)):
        try:
            found = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)
        except OSError as exc:
            raise ScenarioError(f"{what}: cannot resolve {host!r} "
                                f"({exc.strerror or exc})") from None
        families[what] = {info[0] for info in found}
        if what == "--peer":
            resolved = {info[4][0] for info in found}
    if listen == peer:
        raise ScenarioError(f"--peer: {args.peer} is this station's own --listen address")
    _check_peer(args.peer, peer, families, resolved)
    from .live.auth import NO_KEY, read_key_file

    if args.key is not None:
        try:
            key = read_key_file(args.key)
        except ValueError as exc:
            raise ScenarioError(f"--key: {exc}") from None
    elif not _is_loopback(listen[0]):
        raise ScenarioError(f"--key: needed to listen on {args.listen}, which is not a "
                            "loopback address: anyone who reaches the port could steer the "
                            "arm (teledelay keygen PATH makes a key for the pair)")
    else:
        key = NO_KEY
    if args.fault_at is not None and args.fault_at < 0:
        raise ScenarioError("--fault-at: must be a sample index, at least 0")
    for flag, fd, mode in (("--hand-fd", args.hand_fd, os.O_RDONLY),
                           ("--monitor-fd", args.monitor_fd, os.O_WRONLY)):
        _check_fd(flag, fd, mode)
    if args.hand_fd is not None and (args.side != "master" or args.device is not None):
        raise ScenarioError("--hand-fd: only the master station's simulated arm has the "
                            "operator's hand" + (" (not with --device)" if args.device else ""))
    sync_timeout = _live_seconds(args.sync_timeout, "--sync-timeout")
    spin = 3e-4
    if args.spin is not None:
        spin = _live_seconds(args.spin, "--spin", low=-1.0)
        if not 0.0 <= spin <= 0.01:
            raise ScenarioError(f"--spin: must be between 0 and 0.01 s, got {args.spin!r}")
    device = None
    if args.device is not None:
        from .devices import device_factory

        try:
            device = device_factory(args.device)
        except ValueError as exc:
            raise ScenarioError(f"--device: {exc}") from None
    scenario = load_scenario(args.scenario, controller=args.controller, overrides=args.set)
    watchdog = _live_watchdog(args, scenario)
    out = _check_out(_given(args.out) or pathlib.Path("runs") / (
        f"station-{args.side}-{scenario_label(scenario)}-{scenario['controller']['name']}-"
        f"{_timestamp()}"), STATION_FILES + (("operator.csv",) if args.hand_fd is not None
                                              else ()))
    from .live import EXIT_INTERRUPTED, Station
    from .live.station import REALTIME_RULE, late_words, timing_line
    from .live.wire import NoPeer

    try:
        station = Station(args.side, scenario, listen, peer, watchdog=watchdog,
                          sync_timeout=sync_timeout, spin=spin, fault_at=args.fault_at,
                          stop=stop, announce=lambda line: print(line, flush=True),
                          realtime=args.realtime, device=device, hand_fd=args.hand_fd,
                          monitor_fd=args.monitor_fd, key=key)
    except OSError as exc:
        raise ScenarioError(f"--listen: cannot use {args.listen} with --peer {args.peer} "
                            f"({exc.strerror or exc})") from None
    except NoPeer as exc:  # a broadcast address the kernel knows as one
        raise ScenarioError(f"--peer: {exc}") from None
    except ValueError as exc:  # the device the factory made does not fit the scenario
        if device is None:
            raise
        raise ScenarioError(f"--device: {exc}") from None
    except Interrupted as exc:  # the loop built, the device opened: nothing ran or written
        print(f"teledelay station {args.side}: {exc} while the station was set up (its "
              "loop built, its device opened); nothing ran", file=sys.stderr)
        return EXIT_INTERRUPTED
    from .live.pairing import PairingError
    from .result import hold_folder

    existed = out.exists()
    try:  # one station per folder: a second one is refused before anything runs
        lock = hold_folder(out, "station")
    except ScenarioError:
        station.close()
        raise

    def let_go():  # a station that ran nothing leaves no folder it made
        if lock is not None:
            lock.close()
        if not existed:
            try:
                out.rmdir()
            except OSError:
                pass

    try:
        code = station.run()
    except PairingError as exc:  # nothing ran: nothing is written
        station.close()
        let_go()
        raise ScenarioError(f"station {args.side}: {exc}") from None
    except BaseException:
        station.write(out)
        raise
    # whatever the ending, what was recorded is kept first; then how far it is from run
    # (a simulation: on a machine that has not compiled it yet, minutes)
    station.write(out)
    if station.k and not args.no_simulation:
        try:
            with stop.waiting():  # a simulation to compare with: Ctrl-C ends it
                if station.vs_simulation() is not None:
                    station.write(out, loop_only=True)
        except Interrupted:
            print(f"station {args.side}: not compared with the simulation (interrupted)",
                  file=sys.stderr)
            code = code or EXIT_INTERRUPTED
    loop = station.loop_figures()
    timing = loop[args.side]
    rx = loop["receive"]
    sync = ("never ran" if station.sync is None else "clocks aligned" if station.sync.synced
            else "no peer answered the clock exchange, ran on its own clock")
    print(f"station {args.side}: {timing_line(timing)}; sent {loop['send']['sent']}, "
          f"received {rx['received']}, watchdog trips {loop['watchdog_trips']}; {sync}")
    vs = loop.get("vs_simulation")
    if vs:
        names = [k for k in vs if k.startswith("rms_")]
        print(f"station {args.side}: vs simulation "
              + ", ".join(f"{k} {vs[k]:.3g} {'N' if k.startswith('rms_f') else 'm'}"
                       for k in names))
    if not timing["realtime"]:
        print(f"station {args.side}: not a real-time run: it {late_words(timing)} "
              f"({REALTIME_RULE})", flush=True)
    if station.message:
        print(f"teledelay station {args.side}: {station.message}", file=sys.stderr)
    print(f"wrote {out}/ ({', '.join(STATION_FILES)})")
    return code


def _check_peer(text, peer, families, resolved):
    """Refuse a ``--peer`` no station can be at: port 0, an address of another family
    than ``--listen``'s, a broadcast, multicast or unspecified address, as given or as
    its name resolves (``resolved``: every address; an IPv4 address mapped into IPv6 is
    judged as itself). One line, before anything runs; a peer that is merely absent is
    the clock exchange's to find."""
    import ipaddress
    import socket

    from .keys import ScenarioError

    host, port = peer
    if port == 0:
        raise ScenarioError(f"--peer: {text}: port 0 is no station's port")
    listen_v6 = families["--listen"] == {socket.AF_INET6}
    if not families["--peer"] & families["--listen"]:
        raise ScenarioError(f"--peer: {text} is an IPv{4 if listen_v6 else 6} address and "
                            f"--listen an IPv{6 if listen_v6 else 4} one: the socket cannot "
                            "send to it")
    for found in sorted(resolved):
        try:
            address = ipaddress.ip_address(found.split("%")[0])
        except ValueError:
            continue
        if address.version == 6 and address.ipv4_mapped is not None:
            address = address.ipv4_mapped
        kind = ("multicast" if address.is_multicast else "unspecified"
                if address.is_unspecified else "broadcast"
                if address == ipaddress.IPv4Address("255.255.255.255") else None)
        if kind is not None:
            named = "" if found == host else f" ({found})"
            raise ScenarioError(f"--peer: {text}{named} is {'an' if kind[0] == 'u' else 'a'} "
                                f"{kind} address, not one station's")


def _is_loopback(host):
    """Whether every address ``host`` names is a loopback one."""
    import ipaddress
    import socket

    try:
        found = {info[4][0] for info in socket.getaddrinfo(host, None, type=socket.SOCK_DGRAM)}
    except OSError:
        return False
    try:
        return bool(found) and all(ipaddress.ip_address(a.split("%")[0]).is_loopback
                                   for a in found)
    except ValueError:
        return False


def _cmd_keygen(args):
    from .keys import ScenarioError
    from .live.auth import write_key_file

    path = pathlib.Path(args.path)
    if not path.parent.is_dir():
        raise ScenarioError(f"keygen: no folder {str(path.parent)!r} to write the key in")
    try:
        write_key_file(path)
    except FileExistsError:
        raise ScenarioError(f"keygen: {path} exists; a key is replaced by removing the old "
                            "one first") from None
    except OSError as exc:
        raise ScenarioError(f"keygen: cannot write {path} ({exc.strerror or exc})") from None
    print(f"wrote {path} (a 32-byte key, readable by its owner only): give both stations "
          "of the pair the same file with --key")
    return 0


def _cmd_live(args):
    from .live import LIVE_FILES, STATION_FILES, run_live
    from .scenario import load_scenario, scenario_label

    scenario = load_scenario(args.scenario, controller=args.controller, overrides=args.set)
    watchdog = _live_watchdog(args, scenario)
    sync_timeout = _live_seconds(args.sync_timeout, "--sync-timeout")
    out = _check_out(_given(args.out) or pathlib.Path("runs") / (
        f"live-{scenario_label(scenario)}-{scenario['controller']['name']}-{_timestamp()}"),
        list(LIVE_FILES) + [f"stations/{side}/{f}" for side in ("master", "slave")
                            for f in STATION_FILES] + ["stations/master.log",
                                                       "stations/slave.log"])
    code = run_live(args, scenario, out, watchdog=watchdog, sync_timeout=sync_timeout)
    if (out / "loop.json").is_file():
        print(f"wrote {out}/ ({', '.join(LIVE_FILES)}, stations/)")
    return code


def _cmd_console(args):
    from .keys import ScenarioError

    try:
        from aiohttp import web  # the console extra
    except ImportError:
        raise ScenarioError("teledelay console needs the console extra: "
                            "pip install 'teledelay[console]'") from None
    import asyncio
    import socket

    from .console.server import Console, make_app
    from .live.wire import parse_address

    host = args.host
    if not 0 <= args.port <= 65535:
        raise ScenarioError(f"--port: {args.port} is not a port (0 to 65535)")
    try:
        parse_address(f"{host}:{args.port}", "--host")
    except ValueError as exc:
        raise ScenarioError(str(exc)) from None
    duration = _live_seconds(args.duration, "--duration")
    if not args.out.strip():
        raise ScenarioError("--out: empty; give the folder of the sessions")
    out = pathlib.Path(args.out)
    if out.exists() and not out.is_dir():
        raise ScenarioError(f"--out: {out} is a file, not a folder")
    console = Console(args.scenario, args.controller, args.set, out, duration,
                      realtime=args.realtime)
    try:  # bound here, so that a port in use is bad input, said in one line
        sock = socket.create_server((host, args.port), family=socket.AF_INET6 if ":" in host
                                    else socket.AF_INET)
    except OSError as exc:
        raise ScenarioError(f"--port: cannot listen on {host}:{args.port} "
                            f"({exc.strerror or exc})") from None
    port = sock.getsockname()[1]
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        sock.close()
        raise ScenarioError(f"--out: cannot make {out} ({exc.strerror or exc})") from None
    shown = f"[{host}]" if ":" in host else host
    print(f"console: http://{shown}:{port}/?token={console.token}", flush=True)
    print(f"console: {args.scenario}, sessions under {out}/; Ctrl-C ends it", flush=True)

    async def serve():
        import signal

        runner = web.AppRunner(make_app(console, host, port), handle_signals=False,
                               access_log=None)
        await runner.setup()
        site = web.SockSite(runner, sock)
        await site.start()
        ended = asyncio.Event()
        loop = asyncio.get_running_loop()
        for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):  # each ends it cleanly
            loop.add_signal_handler(s, ended.set)
        try:
            await ended.wait()
        finally:  # a running session is stopped and written
            await runner.cleanup()

    asyncio.run(serve())
    if console.message:
        print(f"console: {console.message}", flush=True)
    return 0


def _number_pair(text, what, low=0.0, integer=False):
    """``"A,B"`` as two finite numbers above ``low`` with ``A <= B``, or ScenarioError."""
    import math

    from .keys import ScenarioError

    parts = [p.strip() for p in str(text).split(",")]
    kind = "whole numbers" if integer else "numbers"
    try:
        if len(parts) != 2:
            raise ValueError
        values = [int(p) if integer else float(p) for p in parts]
    except ValueError:
        raise ScenarioError(f"{what}: expected two {kind} A,B, got {text!r}") from None
    if not all(math.isfinite(v) and v > low for v in values):
        raise ScenarioError(f"{what}: both must be finite and above {low:g}, got {text!r}")
    if not integer and values[0] > values[1]:
        raise ScenarioError(f"{what}: the first must not exceed the second, got {text!r}")
    return values


def _or_default(text, default):
    """An ``A,B`` option as given (an empty one is refused by :func:`_number_pair`), or
    its default when absent."""
    return ",".join(map(str, default)) if text is None else text


def _cmd_analyze(args):
    import math

    from .analysis import (DEFAULT_AMPLITUDE, DEFAULT_BE, DEFAULT_COUNT, DEFAULT_FREQUENCIES,
                           DEFAULT_GRID, DEFAULT_KE, load_zwidth_spec, log_frequencies,
                           probe_cases, run_zwidth, transparency, write_transparency,
                           zwidth_maps)
    from .controllers import check_controller_names
    from .keys import ScenarioError
    from .scenario import load_scenario, override_items, scenario_label

    if args.controller is not None and args.controllers is not None:
        raise ScenarioError("--controllers: give --controller or --controllers, not both")
    if args.controllers is not None:
        names = check_controller_names(
            [c.strip() for c in args.controllers.split(",") if c.strip()], "--controllers")
    elif args.controller is not None:
        names = check_controller_names([args.controller], "--controller")
    else:
        names = [None]
    if args.workers is not None and args.workers < 1:
        raise ScenarioError("--workers: must be at least 1")
    base = load_scenario(args.scenario, controller=names[0], overrides=args.set)
    if names == [None]:
        names = [base["controller"]["name"]]
    if args.zwidth:
        for flag, value in (("--frequencies", args.frequencies), ("--count", args.count),
                            ("--amplitude", args.amplitude), ("--point", args.point),
                            ("--settle", args.settle), ("--wait", args.wait)):
            if value is not None:
                raise ScenarioError(f"{flag}: a transparency option, not used with --zwidth")
        _need_pyarrow()
        kmin, kmax = _number_pair(_or_default(args.ke, DEFAULT_KE), "--ke")
        bmin, bmax = _number_pair(_or_default(args.be, DEFAULT_BE), "--be")
        nk, nb = _number_pair(_or_default(args.grid, DEFAULT_GRID), "--grid",
                              integer=True)
        if nk * nb > 10000:
            raise ScenarioError(f"--grid: {nk} x {nb} walls is more than 10000")
        spec = load_zwidth_spec(args.scenario, names, dict(override_items(args.set)),
                                log_frequencies(kmin, kmax, nk), log_frequencies(bmin, bmax, nb))
        out = _check_out(_given(args.out) or pathlib.Path("runs") / (
            f"zwidth-{scenario_label(base)}-{_timestamp()}"),
            ["zwidth.png", "zwidth.parquet", "zwidth-sweep/results.parquet",
             "zwidth-sweep/sweep.toml", "zwidth-sweep/.sweep/journal.jsonl"])
        summary, paths = run_zwidth(spec, out, workers=args.workers, scheduler=args.scheduler)
        for name, (_, _, grid) in zwidth_maps(out / "zwidth-sweep").items():
            print(f"{name:<15} stable on {int((grid == 3).sum())} of {grid.size} walls")
        print(f"zwidth: {summary['runs']} runs ({summary['ran']} run now, {summary['skipped']} "
              f"skipped; {summary['unstable']} unstable, {summary['failed']} failed)")
        print(f"wrote {out}/ (zwidth.png, zwidth.parquet, zwidth-sweep/)")
        return 0
    for flag, value in (("--ke", args.ke), ("--be", args.be), ("--grid", args.grid),
                        ("--scheduler", args.scheduler)):
        if value is not None:
            raise ScenarioError(f"{flag}: a Z-width option, used only with --zwidth")
    fmin, fmax = _number_pair(_or_default(args.frequencies, DEFAULT_FREQUENCIES),
                              "--frequencies")
    nyquist_tenth = 0.05 / base["simulation"]["dt"]
    if fmax > nyquist_tenth:
        raise ScenarioError(f"--frequencies: {fmax:g} Hz is above {nyquist_tenth:g} Hz, a tenth "
                            "of the sampling's Nyquist frequency (simulation.dt)")
    count = DEFAULT_COUNT if args.count is None else args.count
    if not 1 <= count <= 200:
        raise ScenarioError(f"--count: from 1 to 200 frequencies, got {count}")
    amplitude = DEFAULT_AMPLITUDE if args.amplitude is None else args.amplitude
    if not (math.isfinite(amplitude) and 0.0 < amplitude <= 0.05):
        raise ScenarioError(f"--amplitude: a finite number of metres in (0, 0.05], got "
                            f"{amplitude:g}")
    for flag, value in (("--settle", args.settle), ("--wait", args.wait)):
        if value is not None and not (math.isfinite(value) and value > 0.0):
            raise ScenarioError(f"{flag}: a finite number of seconds above 0, got {value:g}")
    point = args.point or "contact"
    frequencies = log_frequencies(fmin, fmax, count)
    prepared = [probe_cases(args.scenario, name, args.set, frequencies, amplitude, point,
                            args.settle, args.wait)
                for name in names]  # every run validated first
    out = _check_out(_given(args.out) or pathlib.Path("runs") / (
        f"analyze-{scenario_label(base)}-{_timestamp()}"), ["transparency.csv",
                                                            "transparency.png"])
    results = [transparency(args.scenario, name, args.set, frequencies, amplitude, point,
                            args.settle, workers=args.workers or 1, prepared=prep,
                            wait=args.wait)
               for name, prep in zip(names, prepared)]
    for res in results:
        for note in res["notes"]:
            print(f"teledelay: warning: {note}", file=sys.stderr)
        if res["wall"] is not None:
            x = res["pose"]["settled"]
            print(f"{res['controller']}: contact pose master x = {x[0]:.4g} m, slave x = "
                  f"{x[len(x) // 2]:.4g} m; second wall k_e = "
                  f"{res['wall']['environment.ke']:g} N/m, b_e = "
                  f"{res['wall']['environment.be']:g} N s/m at wall_x = "
                  f"{res['wall']['environment.wall_x']:.4g} m")
        print(f"{res['controller']} ({point}): f (Hz), |Z_t|, phase (deg), |Z_e| (N s/m)")
        for f, zt, ze in zip(res["frequency"], res["zt"], res["ze"]):
            print(f"  {f:8.4g}  {abs(zt):10.4g}  {math.degrees(math.atan2(zt.imag, zt.real)):7.1f}"
                  f"  {abs(ze):10.4g}")
    write_transparency(results, out)
    print(f"wrote {out}/ (transparency.csv, transparency.png)")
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
    p = sub.add_parser("sweep", help="many runs from a sweep spec, resumable")
    p.add_argument("spec", help="built-in sweep name (paper-delay-map) or sweep spec TOML")
    p.add_argument("--out", required=True, help="output folder (results.parquet, maps)")
    p.add_argument("--workers", type=int, help="local worker processes (default: every core)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="run on a Dask distributed cluster, e.g. tcp://10.0.0.5:8786")
    p.add_argument("--retry-failed", action="store_true", help="run again the runs that raised")
    p.set_defaults(func=_cmd_sweep)
    p = sub.add_parser("animate", help="an animation of a run's arms, GIF or MP4")
    p.add_argument("run_dir", metavar="RUN_DIR", help="the --out folder of teledelay run")
    p.add_argument("--out", help="the file to write, .gif or .mp4 (default RUN_DIR/animation.gif)")
    p.add_argument("--fps", type=float, default=10.0,
                   help="frames per second of the run, 1 to 50 for a GIF, 1 to 120 for an "
                   "MP4 (default 10; at most 600 frames, a longer run plays faster)")
    p.set_defaults(func=_cmd_animate)
    p = sub.add_parser("plot-sweep", help="stability and metric maps of a sweep")
    p.add_argument("folder", help="the --out folder of a sweep")
    p.add_argument("--metric", default="settling_time", help="metric to map (default settling_time)")
    p.add_argument("--keys", help="the swept keys to map, one or two, comma-separated")
    p.set_defaults(func=_cmd_plot_sweep)
    p = sub.add_parser("station", help="one side of a real loop, in real time, over UDP")
    p.add_argument("side", choices=("master", "slave"), help="which side this station is")
    p.add_argument("scenario", help="built-in scenario name or TOML file")
    p.add_argument("--controller", help="controller to run instead of the scenario's")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override a scenario key (TOML value); repeatable")
    p.add_argument("--listen", required=True, metavar="HOST:PORT", help="UDP address to bind")
    p.add_argument("--peer", required=True, metavar="HOST:PORT",
                   help="UDP address of the other station")
    p.add_argument("--out", help="output folder (default runs/station-<side>-<scenario>-...)")
    p.add_argument("--watchdog", metavar="SECONDS",
                   help="zero force when no packet came for this long beyond the expected "
                        "delay (default live.watchdog, else 0.1)")
    p.add_argument("--sync-timeout", default="10", metavar="SECONDS",
                   help="longest wait for the peer's clock exchange (default 10)")
    p.add_argument("--spin", metavar="SECONDS", help="busy wait before each sample (default 3e-4)")
    p.add_argument("--realtime", action="store_true",
                   help="run the loop under SCHED_FIFO where the system allows it")
    p.add_argument("--no-simulation", action="store_true",
                   help="do not simulate the scenario at the end to say how far the run is "
                        "from it (vs_simulation; live and the console compare the merged "
                        "run themselves)")
    p.add_argument("--device", metavar="MODULE:CALLABLE",
                   help="the arm to drive: a factory (loop, side) -> teledelay.devices.Device "
                        "(default: the scenario's simulated arm; docs/devices.md)")
    p.add_argument("--hand-fd", type=int, metavar="FD",
                   help="master only: read the operator's hand reference from this open file "
                        "descriptor, a line x,y (or x,y,z) per position, m from the start pose, "
                        "instead of operator.reference (the console's pointer); the rows are "
                        "written as operator.csv")
    p.add_argument("--monitor-fd", type=int, metavar="FD",
                   help="stream the station's samples as JSON lines to this open file "
                        "descriptor as it runs, 50 a second")
    p.add_argument("--key", metavar="PATH",
                   help="the pair's pre-shared key (teledelay keygen); needed unless "
                        "listening on a loopback address")
    p.add_argument("--fault-at", type=int, help=argparse.SUPPRESS)  # test hook: NaN force
    p.set_defaults(func=_cmd_station)
    p = sub.add_parser("keygen", help="write a fresh pre-shared key for a station pair")
    p.add_argument("path", help="the key file to create (mode 0600; never overwritten)")
    p.set_defaults(func=_cmd_keygen)
    p = sub.add_parser("console", help="a person in the loop: the browser operator station "
                                       "over the live loop (needs the console extra)")
    p.add_argument("scenario", nargs="?", default="paper-fig3",
                   help="built-in scenario name or TOML file (default paper-fig3)")
    p.add_argument("--controller", help="controller to run instead of the scenario's")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override a scenario key (TOML value); repeatable")
    p.add_argument("--host", default="127.0.0.1",
                   help="address to serve the page on (default 127.0.0.1; the token is "
                        "required on every address)")
    p.add_argument("--port", type=int, default=8765, help="port (default 8765; 0: any free)")
    p.add_argument("--out", default="sessions", help="folder of the sessions (default sessions/)")
    p.add_argument("--duration", default="300", metavar="SECONDS",
                   help="the longest a session runs before it stops by itself (default 300)")
    p.add_argument("--realtime", action="store_true",
                   help="run both stations' loops under SCHED_FIFO where the system allows "
                        "it (as teledelay live --realtime)")
    p.set_defaults(func=_cmd_console)
    p = sub.add_parser("live", help="both stations as processes on loopback, in real time")
    p.add_argument("scenario", help="built-in scenario name or TOML file")
    p.add_argument("--controller", help="controller to run instead of the scenario's")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override a scenario key (TOML value); repeatable")
    p.add_argument("--out", help="output folder (default runs/live-<scenario>-<controller>-<time>)")
    p.add_argument("--watchdog", metavar="SECONDS",
                   help="each station's watchdog beyond the expected delay (default 0.1)")
    p.add_argument("--sync-timeout", default="60", metavar="SECONDS",
                   help="longest wait of each station for the other's clock exchange "
                        "(default 60: the two may load their kernels at different speeds)")
    p.add_argument("--realtime", action="store_true",
                   help="run both stations' loops under SCHED_FIFO where the system allows it")
    p.set_defaults(func=_cmd_live)
    p = sub.add_parser("analyze", help="transparency (Z_t against Z_e, hybrid parameters) "
                                       "or Z-width, by probing the loop")
    p.add_argument("scenario", help="built-in scenario name or TOML file")
    p.add_argument("--controller", help="controller to run instead of the scenario's")
    p.add_argument("--controllers", metavar="A,B,...",
                   help="several controllers, comma-separated (one curve or map each)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override a scenario key (TOML value); repeatable")
    p.add_argument("--out", help="output folder (default runs/analyze-<scenario>-<time>, "
                                 "runs/zwidth-<scenario>-<time>)")
    p.add_argument("--frequencies", metavar="FMIN,FMAX",
                   help="probed band, Hz, log-spaced (default 0.05,5)")
    p.add_argument("--count", type=int, help="number of frequencies (default 8)")
    p.add_argument("--amplitude", type=float, metavar="M",
                   help="amplitude of the hand reference's sine, m (default 0.005)")
    p.add_argument("--point", choices=("contact", "free"),
                   help="operating point probed (default contact)")
    p.add_argument("--settle", type=float, metavar="SECONDS",
                   help="time at the operating point before the sine starts "
                        "(default max(10 s, 30 round trips))")
    p.add_argument("--wait", type=float, metavar="SECONDS",
                   help="time from the sine's start to the measured periods, whole periods "
                        "(default max(4 s, 40 round trips))")
    p.add_argument("--zwidth", action="store_true",
                   help="map the walls (k_e, b_e) each controller renders stably, by a sweep")
    p.add_argument("--ke", metavar="KMIN,KMAX", help="Z-width: wall stiffness range, N/m, "
                                                      "log-spaced (default 10,3000)")
    p.add_argument("--be", metavar="BMIN,BMAX", help="Z-width: wall damping range, N s/m, "
                                                      "log-spaced (default 0.1,30)")
    p.add_argument("--grid", metavar="NK,NB", help="Z-width: grid size (default 6,6)")
    p.add_argument("--workers", type=int, help="worker processes (default 1; Z-width: every "
                                                "core)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="Z-width on a Dask distributed cluster, e.g. tcp://10.0.0.5:8786")
    p.set_defaults(func=_cmd_analyze)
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
    except BrokenPipeError:  # the reader left (teledelay list | head): not an error
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


def console(argv=None):
    """The ``teledelay`` program: :func:`main`, then the objects it made are left to the
    process's end. The interpreter's exit otherwise runs the cycle collector over every
    object numba and the run made, 0.4 s of each command on a 2-core machine; frozen
    (``gc.freeze``), they are freed by the exit itself. A program that calls
    :func:`main` itself (the tests do) keeps its collector as it was."""
    import gc

    try:
        return main(argv)
    finally:
        gc.freeze()


if __name__ == "__main__":
    sys.exit(console())

"""The result of one run, and the files ``teledelay run`` writes for it."""

import json
import os
import pathlib
import tempfile

import numpy as np

__all__ = ["Result", "write_run", "check_output_folder", "hold_folder", "RUN_FILES"]

RUN_FILES = ("trace.csv", "metrics.json", "scenario.toml", "plot.png")

_UMASK = os.umask(0)
os.umask(_UMASK)


class Result:
    """What :func:`teledelay.simulate` returns.

    Attributes
    ----------
    scenario : dict
        The fully resolved scenario that ran.
    trace : dict of str -> ndarray
        One entry per trace column (``t, xm, ym, xs, ys, fhx, ...`` and the
        controller's internal signals), one value per control sample.
    metrics : dict
        The figures of merit (see :mod:`teledelay.metrics`), as in ``metrics.json``.
    """

    def __init__(self, scenario, trace, metrics):
        self.scenario = scenario
        self.trace = trace
        self.metrics = metrics

    @property
    def stable(self):
        """False if the run diverged and was stopped early."""
        return bool(self.metrics["stable"])

    @property
    def controller(self):
        return self.scenario["controller"]["name"]

    @property
    def warnings(self):
        return list(self.metrics.get("warnings", []))

    def __repr__(self):
        from .scenario.resolved import scenario_label

        return (f"<Result {scenario_label(self.scenario)} controller={self.controller} "
                f"samples={self.metrics['samples']} stable={self.stable}>")


def atomic_write(path, writer, mode="w"):
    """Write through a temporary file beside ``path`` and rename it into place."""
    path = pathlib.Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        os.chmod(tmp, 0o666 & ~_UMASK)
        with os.fdopen(fd, mode) as fh:
            writer(fh)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def hold_folder(path, who, lockfile=None, where="--out"):
    """Hold a folder for this process alone (``flock``), or refuse at once.

    ``lockfile`` None: the folder ``path`` itself is locked (created first, with its
    parents; no file is added to it); else the file ``lockfile``, which keeps this
    process's id for the refusal to name. Returns what holds the lock (close it to let
    go; the OS lets go when the process ends, however it ends), or None where there is
    no ``flock`` (not POSIX). Raises :class:`~teledelay.keys.ScenarioError` naming
    ``where`` when another process holds it: ``"--out: runs/x is in use by another
    station"``.
    """
    from .keys import ScenarioError

    try:
        import fcntl
    except ImportError:
        return None
    target = pathlib.Path(path if lockfile is None else lockfile)
    try:
        if lockfile is None:
            target.mkdir(parents=True, exist_ok=True)
            fd = os.open(target, os.O_RDONLY | os.O_DIRECTORY)
            fh = None
        else:
            fh = open(target, "a+")
            fd = fh.fileno()
    except OSError as exc:
        raise ScenarioError(f"{where}: cannot lock {target} ({exc.strerror})") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        holder = ""
        if fh is not None:
            fh.seek(0)
            holder = f" (pid {fh.read().strip() or 'unknown'})"
            fh.close()
        else:
            os.close(fd)
        raise ScenarioError(f"{where}: {path} is in use by another {who}{holder}; wait for "
                            "it to end or use another folder") from None
    if fh is None:
        return _FolderLock(fd)
    fh.seek(0)
    fh.truncate()
    fh.write(f"{os.getpid()}\n")
    fh.flush()
    return fh


class _FolderLock:
    """The open folder a lock is held on: :meth:`close` lets it go."""

    def __init__(self, fd):
        self.fd = fd

    def close(self):
        if self.fd is not None:
            os.close(self.fd)
            self.fd = None


def check_output_folder(path, files=RUN_FILES, where="--out"):
    """Check, before anything runs, that ``files`` can be written into the folder ``path``.

    The folder may not exist yet (it is created with its parents when the results are
    written); nothing is created here. Raises :class:`~teledelay.keys.ScenarioError`
    with one line naming ``where``: an empty path, a path that is a file or lies below
    one, a folder (or the nearest existing parent) where a file cannot be created, or a
    result file name that is taken by a folder. ``files`` may name files in subfolders
    (``"adaptive/trace.csv"``). Returns the path.
    """
    from .keys import ScenarioError

    if path is None or str(path).strip() == "":
        raise ScenarioError(f"{where}: the output folder must not be empty")
    p = pathlib.Path(path)
    if p.exists() and not p.is_dir():
        raise ScenarioError(f"{where}: {path} exists and is not a folder")
    existing = p
    while not existing.exists():
        if existing.parent == existing:
            break
        existing = existing.parent
    if not existing.is_dir():
        raise ScenarioError(f"{where}: {existing} is a file, so {path} cannot be created")
    try:  # the one honest test of writability (permissions, read-only mounts, root)
        fd, probe = tempfile.mkstemp(prefix=".teledelay-write-test.", dir=existing)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise ScenarioError(f"{where}: cannot write into {existing} ({exc.strerror})") from None
    for name in files:
        target = p / name
        if target.is_dir():
            raise ScenarioError(f"{where}: {target} is a folder, so the result file "
                                f"{pathlib.Path(name).name} cannot be written there")
        for parent in target.relative_to(p).parents:
            if str(parent) != "." and (p / parent).exists() and not (p / parent).is_dir():
                raise ScenarioError(f"{where}: {p / parent} is a file, so {target} cannot be "
                                    "written")
    return p


_CSV_BLOCK_ROWS = 4096  # rows formatted at once: the memory of a long run's text stays bounded


def write_trace_csv(result, path):
    columns = list(result.trace)
    data = np.column_stack([result.trace[c] for c in columns]) if columns else np.zeros((0, 0))

    def writer(fh):  # as np.savetxt(fmt="%.10g") writes it, one formatting call a block
        fh.write(",".join(columns) + "\n")
        if data.size:
            row = ",".join(["%.10g"] * data.shape[1]) + "\n"
            for start in range(0, data.shape[0], _CSV_BLOCK_ROWS):
                block = data[start:start + _CSV_BLOCK_ROWS]
                fh.write((row * block.shape[0]) % tuple(block.ravel().tolist()))

    atomic_write(path, writer)


def write_run(result, out_dir, plot=True, plotter=None):
    """Write ``trace.csv``, ``metrics.json``, ``scenario.toml`` and ``plot.png``.

    ``plotter``: a :class:`~teledelay.plot_process.Plotter` to draw the figure with
    (``teledelay run``'s, started before the run), while the other files are written.
    """
    from .scenario import to_toml

    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if plot and plotter is not None:
        plotter.draw(result, out / "plot.png")
    write_trace_csv(result, out / "trace.csv")
    atomic_write(out / "metrics.json",
                  lambda fh: fh.write(json.dumps(result.metrics, indent=2) + "\n"))
    atomic_write(out / "scenario.toml", lambda fh: fh.write(to_toml(result.scenario)))
    if plot and plotter is not None:
        plotter.wait()
    elif plot:
        from .plots import plot_run

        plot_run(result, out / "plot.png")
    return out

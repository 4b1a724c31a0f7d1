"""The one place where the package chooses how its per-sample kernels are compiled.

Every kernel of the simulation loop (plant, channel, controller halves) is written in
the subset of Python and NumPy that numba compiles, and decorated with :func:`kernel`.
Compiled code is cached on disk, so a second process does not compile again.

numba keys a cached function on its own source file only, not on the files of the
functions it calls. The loop that wires the blocks together would then survive an
edit of a controller in another file and run stale machine code. To rule that out the
cache lives in a folder named after a hash of every source file that holds compiled
code: any edit to one of them starts a fresh cache. ``NUMBA_CACHE_DIR``, when set, is
the parent of that folder. Setting ``NUMBA_DISABLE_JIT=1`` runs the same source as plain Python.
"""

import hashlib
import os
import pathlib

import numba

__all__ = ["kernel", "inline_kernel", "cache_dir"]

_PACKAGE = pathlib.Path(__file__).resolve().parent


def _source_hash():
    """Hash of every source file that defines or dispatches compiled code."""
    digest = hashlib.sha1()
    for path in sorted(_PACKAGE.rglob("*.py")):
        text = path.read_bytes()
        if b"@kernel" in text or b"overload(" in text or path.name == "_jit.py":
            digest.update(str(path.relative_to(_PACKAGE)).encode())
            digest.update(text)
    return digest.hexdigest()[:16]


def _choose_cache_dir():
    parent = os.environ.get("NUMBA_CACHE_DIR")
    if parent:
        base = pathlib.Path(parent)
    else:
        xdg = os.environ.get("XDG_CACHE_HOME")
        base = (pathlib.Path(xdg) if xdg else pathlib.Path.home() / ".cache") / "teledelay"
    folder = base / f"numba-{_source_hash()}"
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / ".write-test"
        probe.write_text("")
        probe.unlink()
    except OSError:
        return None  # not writable: numba falls back to its own locations
    return str(folder)


cache_dir = _choose_cache_dir()
if cache_dir is not None:
    numba.config.CACHE_DIR = cache_dir


def kernel(fn):
    """Compile ``fn`` in nopython mode with an on-disk cache.

    ``error_model="numpy"`` makes a division by zero give ``inf``/``nan`` (which the
    simulator's divergence check then catches) rather than raise inside the loop.
    """
    return numba.njit(cache=True, error_model="numpy")(fn)


def inline_kernel(fn):
    """:func:`kernel`, inlined into its callers at numba's IR level.

    For the small functions of the innermost loop (the plant is evaluated sixteen times
    per control period): inlined, the reference counts of the arrays they are handed
    cancel out instead of costing an atomic operation per array per call.
    """
    return numba.njit(cache=True, error_model="numpy", inline="always")(fn)

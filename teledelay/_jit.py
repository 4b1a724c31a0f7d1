"""The one place where the package chooses how its per-sample kernels are compiled.

Every kernel of the simulation loop (plant, channel, controller halves) is written in
the subset of Python and NumPy that numba compiles, and decorated with :func:`kernel`.
Compiled code is cached on disk, so a second process does not compile again.

numba keys a cached function on its own source file only, not on the files of the
functions it calls: the loop that wires the blocks together would survive an edit of a
controller in another file and run stale machine code. Here a kernel's cache entry is
keyed on its own module *and every module of the package it imports, directly or
through others* (read from the modules' import statements): an edit to one module
recompiles exactly the kernels that depend on it, and nothing else. The cache lives in
``~/.cache/teledelay/kernels`` (``$XDG_CACHE_HOME/teledelay``, or under
``NUMBA_CACHE_DIR`` when set); folders of older cache layouts are removed.

Each version of a module's dependency closure has a folder of its own
(``kernels/<module path>/<stamp>``): two installed versions of the package (two
virtual environments, a checkout and a release) share the cache root without ever
reading each other's index files, which numba unpickles before it compares stamps and
which name the types of the version that wrote them. Folders of a module's other
versions that have not been written for :data:`STALE_AFTER_DAYS` days are removed.
Setting ``NUMBA_DISABLE_JIT`` to a non-zero integer runs the same source as plain
Python (:func:`jit_disabled`). The rules a kernel follows: ``docs/kernels.md``.

The loop's kernels (:func:`kernel`, :func:`inline_kernel`) allocate nothing and are
compiled without numba's reference counting, which cost more than their arithmetic
(:func:`_without_runtime`); the few that allocate are :func:`allocating_kernel`.

The first run that compiles the simulation loop for a controller says so on the
terminal, with what it compiles and how long it took (:func:`announce_compilation`).
"""

import ast
import atexit
import functools
import hashlib
import json
import os
import pathlib
import pickle
import re
import shutil
import sys
import tempfile
import time

import numba
from numba.core import caching
from numba.core import types as numba_types

__all__ = ["kernel", "inline_kernel", "allocating_kernel", "loop_kernel", "cache_dir",
           "dependency_stamp", "types_stamp", "foreign_types", "announce_compilation",
           "jit_disabled", "bind",
           "STALE_AFTER_DAYS"]

_PACKAGE = pathlib.Path(__file__).resolve().parent
_LAYOUT = "kernels"  # the cache layout of this module; other folders beside it are stale
STALE_AFTER_DAYS = 14  # a module version's cache folder unused this long is removed


# --------------------------------------------------------------------------- dependencies

def _module_name(path):
    rel = path.relative_to(_PACKAGE.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


@functools.lru_cache(maxsize=None)
def _modules():
    """``{module name: path}`` of every source file of the package."""
    return {_module_name(p): p for p in sorted(_PACKAGE.rglob("*.py"))}


def _resolve(current, statement):
    """Package modules named by one import statement (:func:`_statements`)."""
    mods = _modules()
    package = current if mods[current].name == "__init__.py" else current.rpartition(".")[0]
    is_from, level, module, names = statement
    if not is_from:
        out = list(names)
    else:
        if level:
            base = package.split(".")
            base = base[:len(base) - (level - 1)]
            prefix = ".".join(base + ([module] if module else []))
        else:
            prefix = module or ""
        # a submodule (``from . import gains``) is that module, not its package: the
        # package's __init__ (which may import every sibling) only when a name of its
        # own is imported (``from .controllers import half_step``)
        out = [f"{prefix}.{a}" if f"{prefix}.{a}" in mods else prefix for a in names]
    return [m for m in out if m in mods]


def _parse_statements(source):
    """The module-level import statements of a source, as ``(is_from, level, module,
    names)``: a kernel can only call what its module's globals hold, while imports
    inside functions serve plain Python code."""
    found = []
    todo = list(ast.parse(source).body)
    while todo:
        node = todo.pop()
        if isinstance(node, ast.Import):
            found.append((False, 0, None, [a.name for a in node.names]))
        elif isinstance(node, ast.ImportFrom):
            found.append((True, node.level, node.module, [a.name for a in node.names]))
        elif isinstance(node, (ast.If, ast.Try, ast.With, ast.ExceptHandler)):
            todo.extend(ast.iter_child_nodes(node))
    return found


_STATEMENTS_FILE = "imports.json"  # in the cache folder: the statements by source digest


@functools.lru_cache(maxsize=None)
def _known_statements():
    """``{source digest: statements}`` kept from earlier processes (parsing the package's
    sources cost a tenth of a second at every start), and whether it changed."""
    table = {}
    if cache_dir is not None:
        try:
            table = json.loads((pathlib.Path(cache_dir) / _STATEMENTS_FILE).read_text())
        except (OSError, ValueError):
            table = {}
        if not isinstance(table, dict):
            table = {}
    return table, [False]


def _save_statements():
    table, changed = _known_statements()
    if not changed[0] or cache_dir is None:
        return
    target = pathlib.Path(cache_dir) / _STATEMENTS_FILE
    try:  # another process may write it too: whole files only, the last one stays
        fd, tmp = tempfile.mkstemp(dir=cache_dir, prefix=".imports-", suffix=".json")
        with os.fdopen(fd, "w") as fh:
            json.dump(table, fh)
        os.replace(tmp, target)
    except OSError:
        pass


def _statements(module):
    source = _source(module)
    digest = hashlib.sha256(source).hexdigest()[:32]
    table, changed = _known_statements()
    found = table.get(digest)
    if not isinstance(found, list):
        found = _parse_statements(source)
        if len(table) > 4096:  # the digests of long-gone versions
            table.clear()
        table[digest] = found
        if not changed[0]:
            atexit.register(_save_statements)
        changed[0] = True
    return [(bool(f), int(level), m, list(names)) for f, level, m, names in found]


@functools.lru_cache(maxsize=None)
def _imports(module):
    found = set()
    for statement in _statements(module):
        found.update(_resolve(module, statement))
    # (the package __init__ files that run on import are not followed: what a kernel's
    # machine code depends on is the functions it calls, named by its own imports)
    found.discard(module)
    return frozenset(found)


@functools.lru_cache(maxsize=None)
def _closure(module):
    seen, todo = {module}, [module]
    while todo:
        for dep in _imports(todo.pop()):
            if dep not in seen:
                seen.add(dep)
                todo.append(dep)
    return tuple(sorted(seen))


@functools.lru_cache(maxsize=None)
def dependency_stamp(path, without=()):
    """Hash of the module at ``path`` and of every package module it depends on.

    ``without``: packages (``"teledelay.controllers"``) whose modules are left out, for a
    kernel keyed on them per signature instead (:func:`loop_kernel`).
    """
    module = _module_name(pathlib.Path(path).resolve())
    digest = hashlib.sha256()
    for name in _closure(module):
        if any(name == p or name.startswith(p + ".") for p in without):
            continue
        digest.update(name.encode())
        digest.update(_source(name))
    return digest.hexdigest()


def _type_modules(ty, found):
    """The modules of the named tuple classes inside a numba type, into ``found``."""
    if isinstance(ty, numba_types.BaseNamedTuple):
        found.add(ty.instance_class.__module__)
    if isinstance(ty, numba_types.BaseTuple):
        for t in ty.types:
            _type_modules(t, found)
    return found


def types_stamp(types, keyed_by=()):
    """Hash of the sources that the named tuple types of a signature come from.

    A module of the packages ``keyed_by`` (a controller's, a plant's) stands for its
    whole dependency closure (:func:`dependency_stamp`); another package module (the
    schedule's wires, an arm model) for its closure without those packages, which the
    types of the signature stand for. (A signature with a type from outside the package
    is never cached: :func:`foreign_types`.)
    """
    types = getattr(types, "args", types)  # a numba Signature, or its argument types
    digest = hashlib.sha256()
    for module in sorted(set().union(set(), *(_type_modules(t, set()) for t in types))):
        digest.update(module.encode())
        if module in _modules():
            home = _PACKAGE.parent.joinpath(*module.split("."))
            home = home / "__init__.py" if home.is_dir() else home.with_suffix(".py")
            inside = any(module == p or module.startswith(p + ".") for p in keyed_by)
            digest.update(dependency_stamp(str(home), () if inside else keyed_by).encode())
    return digest.hexdigest()


@functools.lru_cache(maxsize=None)
def _source(module):
    """The bytes of a package module's source, read once per process."""
    return _modules()[module].read_bytes()


# --------------------------------------------------------------------------- the cache

def _choose_cache_root():
    parent = os.environ.get("NUMBA_CACHE_DIR")
    if parent:
        return pathlib.Path(parent)
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (pathlib.Path(xdg) if xdg else pathlib.Path.home() / ".cache") / "teledelay"


def _prepare(root):
    """The kernels folder under ``root``, writable, with stale layouts removed; or None."""
    folder = root / _LAYOUT
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / ".write-test"
        probe.write_text("")
        probe.unlink()
    except OSError:
        return None  # not writable: numba falls back to its own locations
    for old in root.glob("numba-*"):  # the layout before: one folder per package hash
        if (re.fullmatch(r"numba-[0-9a-f]{16}", old.name) and old.is_dir()
                and any(sub.name.startswith("controllers_") for sub in old.iterdir())):
            shutil.rmtree(old, ignore_errors=True)
    return folder


@functools.lru_cache(maxsize=None)
def _remove_stale_versions_once(module_folder, keep):
    """:func:`_remove_stale_versions`, once per module folder and process (each of a
    module's kernels asks for it)."""
    _remove_stale_versions(module_folder, keep)


def _remove_stale_versions(module_folder, keep):
    """Remove the folders of a module's other versions not written for a while."""
    if not module_folder.is_dir():
        return
    limit = time.time() - STALE_AFTER_DAYS * 86400.0
    for version in module_folder.iterdir():
        try:
            if version.suffix in (".nbi", ".nbc") and version.is_file():
                version.unlink()  # the layout before: one index for every version
                continue
            if (version.name != keep and version.is_dir()
                    and re.fullmatch(r"[0-9a-f]{16}", version.name)
                    and version.stat().st_mtime < limit):
                shutil.rmtree(version, ignore_errors=True)
        except OSError:
            pass


class _PackageCacheLocator(caching._SourceFileBackedLocatorMixin, caching._CacheLocator):
    """Cache entries of the package's kernels, stamped with their dependency closure."""

    def __init__(self, py_func, py_file):
        self._py_file = py_file
        self._lineno = py_func.__code__.co_firstlineno
        self._without = getattr(py_func, "teledelay_keyed_by", ())
        rel = pathlib.Path(py_file).resolve().relative_to(_PACKAGE)
        module_folder = pathlib.Path(cache_dir, *rel.with_suffix("").parts)
        if self._without:  # its stamp is not its module's: a folder of its own, or the
            # two current versions would remove each other once unused for a while
            module_folder = module_folder / py_func.__qualname__
        stamp = dependency_stamp(py_file, self._without)[:16]
        _remove_stale_versions_once(module_folder, stamp)
        self._cache_path = str(module_folder / stamp)

    def get_cache_path(self):
        return self._cache_path

    def get_source_stamp(self):
        return dependency_stamp(self._py_file, self._without)

    @classmethod
    def from_function(cls, py_func, py_file):
        if cache_dir is None:
            return None
        try:
            pathlib.Path(py_file).resolve().relative_to(_PACKAGE)
        except ValueError:
            return None
        return super().from_function(py_func, py_file)


def _tolerant(load_index):
    """numba's index loading, for an index this process cannot read whole.

    A loop's index holds the argument types of every signature compiled into it, pickled.
    A controller defined outside the package (a user's script, a test) puts its own
    types there; a process that cannot import them would fail on the whole index. It is
    taken as empty instead: the loop compiles again, and the index is written anew.
    """
    @functools.wraps(load_index)
    def load(self):
        try:
            return load_index(self)
        except (ImportError, AttributeError, EOFError, pickle.UnpicklingError):
            if cache_dir is None or not str(self._index_path).startswith(cache_dir):
                raise  # not the package's cache: numba's own behaviour
            return {}

    load.teledelay_tolerant = True
    return load


_folder = _prepare(_choose_cache_root())
cache_dir = None if _folder is None else str(_folder)
if _PackageCacheLocator not in caching.CacheImpl._locator_classes:
    caching.CacheImpl._locator_classes.insert(0, _PackageCacheLocator)
if not getattr(caching.IndexDataCacheFile._load_index, "teledelay_tolerant", False):
    caching.IndexDataCacheFile._load_index = _tolerant(caching.IndexDataCacheFile._load_index)


def jit_disabled():
    """Whether numba runs the kernels as plain Python (``NUMBA_DISABLE_JIT`` set to a
    non-zero integer, as numba reads it)."""
    return bool(numba.config.DISABLE_JIT)


def bind(dispatcher, *args):
    """The compiled entry of ``dispatcher`` for the types of ``args``, to call from Python.

    A call through numba's dispatcher types every argument first, each array of each
    named tuple: for the paper's arm plant (35 arrays) that is 9 us, against 0.7 us for
    the sense kernel itself; for a controller half's step, 14 of 19 us. A kernel called
    once per sample from Python (a live station, a device) calls its entry instead,
    typed here once. The entry does not check its arguments: every later call must pass
    arguments of exactly these types (the caller's own state and buffers, never the
    user's arrays). Compiled, or loaded from the cache, as the dispatcher would; with
    ``NUMBA_DISABLE_JIT`` it is the Python function itself.
    """
    if jit_disabled() or not hasattr(dispatcher, "compile"):
        return dispatcher
    return dispatcher.compile(tuple(numba.typeof(a) for a in args))


def _without_runtime():
    """numba's options that compile a kernel without its reference-counting runtime.

    numba counts references to every array a compiled function touches: one atomic
    increment when a function is entered, or an array is taken out of a tuple, and one
    decrement when it is let go. The loop's kernels take their arrays out of named tuples
    (the arms, the scratch, the controllers' states) hundreds of times per sample. One
    RK4 step of the paper's two-link plant called the counting functions over 260 times,
    and the counts cost more than the arithmetic: the plant took 6.0 us per sample with
    them and 1.3 us without. A per-sample kernel allocates
    nothing (every array it uses is owned by the Python objects of the run, alive for
    the whole call), so it needs no counts. numba's option for this, ``_nrt``, is
    private: were a release to drop it, the kernels compile with the counting (slower,
    and ``tests/test_jit_cache.py`` says so) rather than not at all.
    """
    from numba.core.cpu import CPUTargetOptions

    return {"_nrt": False} if hasattr(CPUTargetOptions, "_nrt") else {}


def options(kind="kernel"):
    """numba's options for a ``kind`` of kernel: ``"kernel"``, ``"inline"`` or
    ``"allocating"`` (the decorators below; a test compiles uncached copies with them)."""
    runtime = _without_runtime()
    if kind == "kernel":
        return dict(cache=True, error_model="numpy", **runtime)
    if kind == "inline":
        return dict(cache=True, error_model="numpy", inline="always", **runtime)
    if kind == "allocating":
        # asked for by name: numba would otherwise give a kernel called from a kernel its
        # caller's options, and the allocation would fail to compile
        return dict(cache=True, error_model="numpy", **({"_nrt": True} if runtime else {}))
    raise ValueError(f"kind must be kernel, inline or allocating, not {kind!r}")


def kernel(fn):
    """Compile ``fn`` in nopython mode with an on-disk cache, for the per-sample loop.

    ``error_model="numpy"`` makes a division by zero give ``inf``/``nan`` (which the
    simulator's divergence check then catches) rather than raise inside the loop.

    A kernel allocates nothing and returns no array, alone or in a tuple (see
    :func:`_without_runtime`). It has no ``np.empty``, no array expressions, no slice
    assignment of one array to another, no ``.copy()`` and no ``np.dot``: such code
    fails to compile, often with "NRT required but not enabled". An array a kernel
    returned would come back without a reference of its own: a tuple's view comes back as
    its whole parent, and a returned argument is freed once too often.
    ``tests/test_jit_cache.py`` checks every compiled kernel's return type. Kernels that
    must allocate are :func:`allocating_kernel`.
    """
    return numba.njit(**options("kernel"))(fn)


def loop_kernel(keyed_by):
    """:func:`kernel` for a loop that compiles other blocks' kernels into itself, cached
    per signature on the sources of its argument types.

    The loop's cache folder and stamp leave out the packages ``keyed_by`` (the
    controllers, the plants); each compiled signature is keyed instead on the modules
    its argument types come from (:func:`types_stamp`). So an edit to one controller
    makes stale the loops of that controller only, not those of every other.
    """
    def wrap(fn):
        fn.teledelay_keyed_by = tuple(keyed_by)  # read by the cache locator
        dispatcher = kernel(fn)
        cache = getattr(dispatcher, "_cache", None)
        index_key = getattr(cache, "_index_key", None)
        if index_key is None:  # without numba's Cache there is nothing to key
            return dispatcher
        load, save = cache.load_overload, cache.save_overload
        cache._index_key = lambda sig, codegen: index_key(sig, codegen) + (
            types_stamp(sig, fn.teledelay_keyed_by),)
        # a signature with a type from outside the package (a controller in a user's
        # script) is compiled in each process and never cached: the sources its code
        # comes from cannot all be known (the step kernel may live in another file than
        # its state, a notebook has no file), and its pickled types would make the
        # shared index unreadable to a process that cannot import them
        cache.load_overload = lambda sig, ctx: None if foreign_types(sig) else load(sig, ctx)
        cache.save_overload = lambda sig, data: None if foreign_types(sig) else save(sig, data)
        return dispatcher

    return wrap


def foreign_types(types):
    """Whether a signature holds a named tuple type defined outside the package."""
    types = getattr(types, "args", types)
    modules = set().union(set(), *(_type_modules(t, set()) for t in types))
    return any(m != __package__ and not m.startswith(__package__ + ".") for m in modules)


def inline_kernel(fn):
    """:func:`kernel`, inlined into its callers at numba's IR level.

    For the small functions of the innermost loop (the plant is evaluated sixteen times
    per control period), where a call would cost more than the function.
    """
    return numba.njit(**options("inline"))(fn)


def allocating_kernel(fn):
    """:func:`kernel` with numba's runtime: for the few kernels that allocate arrays or
    return them. They are called from Python, or in the loop where their own work dwarfs
    the reference counts (the BLAS products of a large estimator)."""
    return numba.njit(**options("allocating"))(fn)


# --------------------------------------------------------------------------- announcing

def _marker(dispatcher, args):
    """A file that exists once ``dispatcher`` has been compiled for these argument types
    with the present sources."""
    if cache_dir is None:
        return None
    signature = [numba.typeof(a) for a in args]
    keyed = getattr(dispatcher.py_func, "teledelay_keyed_by", ())
    stamp = dependency_stamp(dispatcher.py_func.__code__.co_filename, keyed)
    if keyed:
        stamp += types_stamp(signature, keyed)
    key = hashlib.sha1((dispatcher.py_func.__qualname__ + ",".join(map(str, signature))
                        + stamp + numba.__version__ + sys.version).encode()).hexdigest()
    return pathlib.Path(cache_dir) / "compiled" / key


COMPILE_TICK = 10.0  # s: how often a compilation in progress says how long it has taken


def announce_compilation(dispatcher, args, what, stream=None, tick=None):
    """Call ``dispatcher(*args)``, saying on ``stream`` (stderr) when it has to compile.

    Returns ``(result, compile_time)``: the call's result, and the seconds spent
    compiling or loading the machine code (0 when it was already in this process), so
    that a run's own time is reported apart from its compilation.

    Whether this machine has compiled it for these argument types and sources is known
    from a marker file written after the first compilation; when it has not, a line
    says what is being compiled before, the elapsed time every ``tick`` seconds while
    it compiles (:data:`COMPILE_TICK`; in place, every second, on a terminal), and how
    long it took after. The compilation runs before the call, not inside it.
    """
    if jit_disabled():
        return dispatcher(*args), 0.0
    marker = _marker(dispatcher, args)
    fresh = marker is not None and not marker.exists()
    if getattr(dispatcher.py_func, "teledelay_keyed_by", ()) and \
            foreign_types([numba.typeof(a) for a in args]):
        fresh, marker = True, None  # never cached: compiled in every process
    stream = stream or sys.stderr
    misses = sum(dispatcher.stats.cache_misses.values())
    signature = tuple(numba.typeof(a) for a in args)
    start = time.perf_counter()
    if signature in dispatcher.overloads:
        return dispatcher(*args), 0.0
    if not fresh:
        dispatcher.compile(signature)  # from the cache
        took = time.perf_counter() - start  # before the call: the run is not the load
        return dispatcher(*args), took
    stream.write(f"teledelay: compiling {what} (once per machine and version; 1 to 6 min "
                 "on two cores, measured: see the README)...\n")
    stream.flush()
    with _Ticker(stream, what, start, COMPILE_TICK if tick is None else tick):
        dispatcher.compile(signature)
    took = time.perf_counter() - start
    compiled = sum(dispatcher.stats.cache_misses.values()) > misses
    stream.write(f"teledelay: {'compiled' if compiled else 'loaded'} {what} in "
                 f"{took:.1f} s; " + ("later runs load it from the cache\n" if marker else
                                      "a controller from outside the package is compiled "
                                      "in every process\n"))
    stream.flush()
    try:
        if marker is not None:
            marker.parent.mkdir(parents=True, exist_ok=True)
            marker.write_text(what + "\n")
    except OSError:
        pass
    return dispatcher(*args), took


class _Ticker:
    """Writes the elapsed time of a long wait on ``stream`` from a thread of its own."""

    def __init__(self, stream, what, start, every):
        import threading

        self.stream, self.what, self.start = stream, what, start
        self.tty = bool(getattr(stream, "isatty", lambda: False)())
        self.every = 1.0 if self.tty else float(every)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        while not self.stop.wait(self.every):
            elapsed = time.perf_counter() - self.start
            if self.tty:
                self.stream.write(f"\r  compiling {self.what}: {elapsed:.0f} s ")
            else:
                self.stream.write(f"teledelay: still compiling {self.what}: {elapsed:.0f} s\n")
            self.stream.flush()

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.stop.set()
        self.thread.join()
        if self.tty:
            self.stream.write("\n")
        return False

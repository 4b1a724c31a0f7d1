"""The compile cache: a kernel's entry depends on its module and on what that imports."""

import os
import subprocess
import sys
import time

import numba
import pytest

import teledelay
from teledelay import _jit


def test_a_kernel_depends_on_the_modules_it_imports_and_on_nothing_else():
    rls = set(_jit._closure("teledelay.controllers.rls"))
    assert "teledelay._jit" in rls
    assert not rls & {"teledelay.controllers.pd_damping", "teledelay.simulation",
                      "teledelay.metrics", "teledelay.scenario"}
    local = set(_jit._closure("teledelay.controllers.local"))
    assert {"teledelay.controllers.rls", "teledelay.models.arm"} <= local
    # the loop dispatches to every registered controller, so it depends on all of them
    loop = set(_jit._closure("teledelay.simulation"))
    assert {"teledelay.controllers.pd_damping", "teledelay.controllers.adaptive",
            "teledelay.channel.delay", "teledelay.models.environment"} <= loop
    assert "teledelay.metrics" not in loop and "teledelay.cli" not in loop


def test_an_edit_changes_the_stamps_of_its_dependents_only(tmp_path, monkeypatch):
    mods = _jit._modules()
    names = ("teledelay.controllers.rls", "teledelay.controllers.local",
             "teledelay.models.environment")
    before = {n: _jit.dependency_stamp(str(mods[n])) for n in names}
    copy = tmp_path / "rls.py"
    copy.write_bytes(mods["teledelay.controllers.rls"].read_bytes() + b"\n# an edit\n")
    edited = dict(mods, **{"teledelay.controllers.rls": copy})
    monkeypatch.setattr(_jit, "_modules", lambda: edited)
    _jit.dependency_stamp.cache_clear()
    _jit._source.cache_clear()  # the sources are read once per process
    try:
        after = {n: _jit.dependency_stamp(str(mods[n])) for n in names}
    finally:
        _jit.dependency_stamp.cache_clear()
        _jit._source.cache_clear()
    assert after["teledelay.controllers.rls"] != before["teledelay.controllers.rls"]
    assert after["teledelay.controllers.local"] != before["teledelay.controllers.local"]
    assert after["teledelay.models.environment"] == before["teledelay.models.environment"]


class _FakeDispatcher:
    """What announce_compilation reads of a numba dispatcher: its overloads, its cache
    statistics, ``compile(signature)`` (which may block on ``gate``) and the call."""

    def __init__(self, compiles, gate=None):
        import collections

        self.py_func = type(self)._target
        self.stats = type("S", (), {"cache_misses": collections.Counter()})()
        self.compiles = compiles
        self.overloads = {}
        self.gate = gate
        self.compilations = self.calls = 0

    @staticmethod
    def _target(x):
        return x

    def compile(self, signature):
        if self.gate is not None:
            assert self.gate(), "the ticker never wrote"
        self.compilations += 1
        if self.compiles:
            self.stats.cache_misses[signature] += 1
        self.overloads[signature] = "machine code"

    def __call__(self, x):
        self.calls += 1
        return x + 1


def test_compilation_is_announced_before_and_after_and_only_the_first_time(tmp_path,
                                                                          monkeypatch):
    import io

    monkeypatch.setattr(_jit, "cache_dir", str(tmp_path))
    monkeypatch.setattr(_jit, "dependency_stamp", lambda path, without=(): "stamp")
    out = io.StringIO()
    fake = _FakeDispatcher(True)
    result, took = _jit.announce_compilation(fake, (1,), "the loop", out)
    assert result == 2 and took > 0.0 and (fake.compilations, fake.calls) == (1, 1)
    lines = out.getvalue().splitlines()
    assert lines[0].startswith("teledelay: compiling the loop")
    assert lines[1].startswith("teledelay: compiled the loop in")
    # in memory already: neither compiled nor loaded again, and no time counted for it
    assert _jit.announce_compilation(fake, (1,), "the loop", out) == (2, 0.0)
    assert fake.compilations == 1 and len(out.getvalue().splitlines()) == 2
    out = io.StringIO()
    assert _jit.announce_compilation(_FakeDispatcher(False), (1,), "the loop", out)[0] == 2
    assert out.getvalue() == ""
    out = io.StringIO()  # other argument types: another compilation
    _jit.announce_compilation(_FakeDispatcher(False), (1.5,), "the loop", out)
    assert "loaded the loop" in out.getvalue()


def test_a_long_compilation_shows_its_elapsed_time(tmp_path, monkeypatch):
    """While it compiles, the elapsed time is written every ``tick`` seconds (the first
    ``reproduce`` used to sit silent for minutes)."""
    import io
    import threading

    monkeypatch.setattr(_jit, "cache_dir", str(tmp_path))
    monkeypatch.setattr(_jit, "dependency_stamp", lambda path, without=(): "stamp")
    two_ticks = threading.Event()

    class Stream(io.StringIO):  # says when the ticker has written twice
        def write(self, text):
            n = super().write(text)
            if self.getvalue().count("still compiling") >= 2:
                two_ticks.set()
            return n

    out = Stream()
    # the compilation ends once the ticker has written twice (or the test fails)
    _jit.announce_compilation(_FakeDispatcher(True, gate=lambda: two_ticks.wait(60.0)),
                              (1,), "the loop", out, tick=0.02)
    lines = out.getvalue().splitlines()
    assert lines[0].startswith("teledelay: compiling the loop")
    assert lines[1].startswith("teledelay: still compiling the loop: ") and lines[1].endswith(" s")
    assert lines[-1].startswith("teledelay: compiled the loop in")


class _Clock:
    """A clock that moves only when told: compiling costs 5 s of it, a call 100 s."""

    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now


@pytest.mark.parametrize("fresh", [True, False], ids=["compiled", "loaded from the cache"])
def test_the_compile_time_is_the_compilation_and_not_the_call(tmp_path, monkeypatch, fresh):
    """The call runs the whole simulation: booking it as compile time made the first run
    of every ``teledelay run`` report a loop 5x faster than it is."""
    import io

    clock = _Clock()
    monkeypatch.setattr(_jit.time, "perf_counter", clock)
    monkeypatch.setattr(_jit, "cache_dir", str(tmp_path))
    monkeypatch.setattr(_jit, "dependency_stamp", lambda path, without=(): "stamp")

    class Timed(_FakeDispatcher):
        def compile(self, signature):
            clock.now += 5.0
            super().compile(signature)

        def __call__(self, x):
            clock.now += 100.0
            return super().__call__(x)

    fake = Timed(True)
    if not fresh:  # a marker from an earlier process: it loads quietly
        marker = _jit._marker(fake, (1,))
        marker.parent.mkdir(parents=True, exist_ok=True)
        marker.write_text("the loop\n")
    result, took = _jit.announce_compilation(fake, (1,), "the loop", io.StringIO(), tick=1e9)
    assert (result, took, clock.now) == (2, 5.0, 105.0)


def test_a_run_reports_its_compilation_apart_from_its_own_time():
    res = teledelay.simulate("paper-fig3", controller="position-force",
                             overrides={"simulation.duration": 0.05})
    assert res.metrics["compile_time"] >= 0.0 and res.metrics["wall_time"] > 0.0
    again = teledelay.simulate("paper-fig3", controller="position-force",
                               overrides={"simulation.duration": 0.05})
    assert again.metrics["compile_time"] == 0.0  # in memory: nothing compiled or loaded


@pytest.mark.slow
def test_the_first_compilation_is_announced_once(tmp_path):
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    code = ("import teledelay\n"
            "teledelay.simulate('paper-fig3', controller='position-force',"
            " overrides={'simulation.duration': 0.01})\n")
    first = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert first.returncode == 0, first.stderr
    assert "compiling the simulation loop for position-force" in first.stderr
    assert "compiled the simulation loop for position-force in" in first.stderr
    again = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert again.returncode == 0 and "compil" not in again.stderr
    stale = tmp_path / "cache" / "numba-0123456789abcdef"
    (stale / "controllers_abc").mkdir(parents=True)
    subprocess.run([sys.executable, "-c", "import teledelay"], env=env, check=True)
    assert not stale.exists() and (tmp_path / "cache" / "kernels").is_dir()


def _locator_for(function):
    return _jit._PackageCacheLocator.from_function(function,
                                                   function.__code__.co_filename)


def test_each_version_of_a_module_has_its_own_cache_folder(monkeypatch, tmp_path):
    """Two installed versions of the package share the cache root but never an index
    file: numba unpickles an index before comparing its stamp, and an index written by
    another version names types that may not exist in this one (that failed CI)."""
    from teledelay.channel import delay

    monkeypatch.setattr(_jit, "cache_dir", str(tmp_path))
    target = next(v.py_func for v in vars(delay).values() if hasattr(v, "py_func"))
    first = _locator_for(target).get_cache_path()
    assert first.endswith(_jit.dependency_stamp(target.__code__.co_filename)[:16])
    monkeypatch.setattr(_jit, "dependency_stamp", lambda path, without=(): "f" * 64)
    second = _locator_for(target).get_cache_path()
    assert second != first and second.endswith("f" * 16)


def test_old_versions_of_a_module_are_removed_once_unused(tmp_path):
    folder = tmp_path / "channel" / "delay"
    old, recent, other = folder / ("a" * 16), folder / ("b" * 16), folder / "notes"
    for path in (old, recent, other):
        path.mkdir(parents=True)
    stale = time.time() - (_jit.STALE_AFTER_DAYS + 1) * 86400.0
    os.utime(old, (stale, stale))
    os.utime(other, (stale, stale))
    (folder / "delay.py.nbi").write_bytes(b"an index of the layout before")
    _jit._remove_stale_versions(folder, keep="c" * 16)
    assert not old.exists() and recent.exists() and other.exists()
    assert not (folder / "delay.py.nbi").exists()


_TYPES_OF_THE_LOOP = """
import sys, numba
from numba.core import serialize
from teledelay.simulation import Simulator, build_loop
from teledelay.scenario import load_scenario
cases = [("paper-fig3", "adaptive"), ("paper-fig3", "position-position"),
         ("wall-probe", "wave-variable"), ("paper-fig3", "position-force")]
types = [numba.typeof(Simulator(build_loop(load_scenario(s, controller=c)))._arguments(1))
         for s, c in cases]
sys.stdout.buffer.write(serialize.dumps(types))
"""


def test_the_loop_argument_types_are_the_same_in_every_process():
    """The compile cache finds an entry by the loop's argument types, pickled by the
    process that compiled it: a type that unpickles unequal in another process (a class
    made anew per process, such as a named tuple built on the fly) makes every run
    compile the loop again. This failed when the packets' offset tuples were made on
    the fly."""
    import pickle

    done = subprocess.run([sys.executable, "-c", _TYPES_OF_THE_LOOP], capture_output=True)
    assert done.returncode == 0, done.stderr.decode(errors="replace")[-4000:]
    written = done.stdout
    here = {}
    exec(_TYPES_OF_THE_LOOP.replace("sys.stdout.buffer.write(serialize.dumps(types))", ""),
         here)
    assert pickle.loads(written) == here["types"]


def _native_body(dispatcher):
    """The LLVM IR of the compiled function itself (not its Python wrapper)."""
    import re

    llvm = next(iter(dispatcher.inspect_llvm().values()))
    name = re.escape(dispatcher.py_func.__qualname__)
    start = re.search(rf"define [^\n]*@_ZN[^\n]*{name}[^\n]*\{{", llvm)
    assert start is not None
    return llvm[start.end():llvm.index("\n}\n", start.end())]


def test_the_plant_counts_no_references():
    """The loop's kernels are compiled without numba's reference counting
    (``_jit.kernel``): with it the plant took 6.0 us per sample of the paper's two-link
    pair instead of 1.3 us, its arrays counted in and out of their named tuples at
    every RK4 stage. Compiled afresh here with the options of ``kernel``, the machine
    code of one RK4 step must call no counting function (it called them over 260
    times); this fails when the option is undone."""
    import numba

    from teledelay.plants import rigid
    from teledelay.simulation import Simulator

    plant = Simulator("paper-fig3").master_plant
    options = {k: v for k, v in rigid.rk4_step.targetoptions.items()
               if k not in ("cache", "nopython")}
    fresh = numba.njit(**options)(rigid.rk4_step.py_func)  # one RK4 step: four evaluations
    fresh(plant.model, plant.data, 0.0, 2.5e-4)
    body = _native_body(fresh)
    assert "@NRT_" not in body
    assert "cos" in body  # the arm's dynamics are inside it


def _uncached(kind, fn):
    return numba.njit(**{k: v for k, v in _jit.options(kind).items() if k != "cache"})(fn)


def test_a_kernel_that_allocates_says_so():
    """An allocating kernel called from a kernel keeps the runtime it asked for (numba
    would otherwise give it its caller's options and refuse the allocation). Compiled
    uncached: a warm cache would answer for an undone option."""
    import numpy as np

    def inner(x):
        return np.sum(x.copy())

    inner = _uncached("allocating", inner)

    def outer(x):
        return inner(x)

    outer = _uncached("kernel", outer)
    assert outer(np.arange(4.0)) == 6.0
    assert _jit.options("allocating")["_nrt"] is True
    assert _jit.options("kernel")["_nrt"] is False


def _array_in(ty):
    from numba.core import types

    if isinstance(ty, types.Array):
        return True
    return isinstance(ty, types.BaseTuple) and any(_array_in(t) for t in ty.types)


def _package_kernels():
    """``(module, dispatcher)`` for every compiled kernel a module of the package holds,
    its own and those it imports (modules of an optional extra that is not installed
    are skipped)."""
    import importlib
    import pkgutil

    from numba.core.registry import CPUDispatcher

    import teledelay

    for info in pkgutil.walk_packages(teledelay.__path__, "teledelay."):
        try:
            module = importlib.import_module(info.name)
        except ImportError:
            continue
        for obj in vars(module).values():
            if isinstance(obj, CPUDispatcher):
                yield info.name, obj


_RETURN_TYPES = """
import json, sys
import numpy as np
sys.path.insert(0, sys.argv[1])
from test_jit_cache import _array_in, _package_kernels
import teledelay
from teledelay.controllers import CONTROLLERS

for controller in CONTROLLERS:
    teledelay.simulate("paper-fig3", controller=controller,
                       overrides={"simulation.duration": 0.01})
teledelay.simulate("planar-3link", overrides={"simulation.duration": 0.01})
teledelay.simulate("paper-fig3", overrides={"simulation.duration": 0.01,
                                            "slave.engine": "mujoco"})
teledelay.simulate("paper-fig3", overrides={"simulation.duration": 0.01,
                                            "controller.estimator": "contact",
                                            "controller.use_stamps": True})
master, slave = teledelay.controller_halves("paper-fig3")
q0 = teledelay.TwoLinkArm().inverse_kinematics([-0.1, 0.25])
master.step(teledelay.Measurements(q=q0, qd=np.zeros(2), qdd=np.zeros(2),
                                   force=np.zeros(2), received=slave.rest_packet,
                                   received_step=-1))
found = [(obj.py_func.__qualname__, str(signature), _array_in(signature.return_type))
         for _, obj in _package_kernels() if obj.targetoptions.get("_nrt") is False
         for signature in obj.nopython_signatures]
print(json.dumps(found))
"""


@pytest.mark.slow
def test_no_kernel_without_the_runtime_returns_an_array(tmp_path):
    """A kernel compiled without the runtime must return no array, alone or in a tuple
    (``_jit.kernel``). Checked on every kernel compiled by runs of every controller,
    a chain arm, the MuJoCo slave, the contact estimator and the stamped predictor, and
    by stepping the halves from Python. They run in a process of their own with an empty
    compile cache: a kernel loaded from the cache has types for its entry point only, and
    the kernels compiled into it would go unchecked (with a warm cache this saw 25, not
    all). It compiles everything: 616 s on a loaded two-core machine, so it is slow; the
    default suite reads the same rule from the sources (``tests/test_kernel_rules.py``)."""
    import json

    pytest.importorskip("pinocchio", reason="the walk runs planar-3link, a URDF arm: "
                        "needs the robots extra")
    pytest.importorskip("mujoco", reason="the walk runs the MuJoCo slave: needs the "
                        "mujoco extra")
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path))
    done = subprocess.run([sys.executable, "-c", _RETURN_TYPES, os.path.dirname(__file__)],
                          capture_output=True, text=True, env=env)
    assert done.returncode == 0, f"the walk's process failed:\n{done.stderr[-4000:]}"
    found = json.loads(done.stdout.strip().splitlines()[-1])
    assert [(name, signature) for name, signature, array in found if array] == []
    assert len(found) > 50


def test_every_kernel_of_the_package_runs_without_the_runtime_but_the_allocating_ones():
    """One decorator per kind (``_jit``): a kernel compiled some other way (a bare
    ``numba.njit`` in a new module) would count references again in the loop. The
    allocating kernels are named here, so a new one is a decision, not an accident."""
    allocating, counted = set(), 0
    for module, obj in _package_kernels():
        if obj.py_func.__module__ != module:  # counted where it is defined
            continue
        counted += 1
        if obj.targetoptions.get("_nrt") is not False:
            allocating.add(f"{module}.{obj.py_func.__name__}")
    assert allocating == {"teledelay.controllers.predictor.rollout",
                          "teledelay.controllers.rls._rls_update_blas",
                          "teledelay.models.arm.base_parameters"}
    assert counted > 100


def test_an_index_naming_a_type_this_process_cannot_import_is_taken_as_empty():
    """A controller defined in a script puts its own types into the loop's index; a
    process that cannot import them (another script, ``teledelay run``) failed on the
    whole index with the unpickling error. In the package's cache it is stale instead
    (the loop compiles again); elsewhere numba's behaviour is kept."""
    import types

    from numba.core import caching

    def unreadable(self):
        raise ModuleNotFoundError("No module named 'my_lab_controller'")

    load = _jit._tolerant(unreadable)
    inside = types.SimpleNamespace(_index_path=os.path.join(_jit.cache_dir, "x", "f.nbi"))
    assert load(inside) == {}
    outside = types.SimpleNamespace(_index_path="/elsewhere/f.nbi")
    with pytest.raises(ModuleNotFoundError):
        load(outside)
    assert caching.IndexDataCacheFile._load_index.teledelay_tolerant is True


def test_an_edit_of_one_controller_makes_stale_its_own_loops_and_no_other(tmp_path,
                                                                          monkeypatch):
    """The loop (``schedule.run_samples``) compiles each controller's kernels into itself.
    Its cache stamp leaves the controllers and plants out, and each signature is keyed
    on the sources of its argument types: an edit to ``adaptive.py`` makes stale the
    adaptive loops only, where it made stale the loop of every controller."""
    from teledelay import schedule
    from teledelay.simulation import Simulator

    keyed = schedule.run_samples.py_func.teledelay_keyed_by
    assert keyed == ("teledelay.controllers", "teledelay.plants")
    signatures = {c: tuple(numba.typeof(a) for a in Simulator(
        "paper-fig3", controller=c, overrides={"simulation.duration": 0.01})._arguments(1))
        for c in ("adaptive", "pd-damping")}

    def stamps():
        return ({c: _jit.types_stamp(s, keyed) for c, s in signatures.items()},
                _jit.dependency_stamp(schedule.__file__, keyed))

    def edit(module, name):
        mods = _jit._modules()
        copy = tmp_path / name
        copy.write_bytes(mods[module].read_bytes() + b"\n# an edit\n")
        monkeypatch.setattr(_jit, "_modules", lambda: dict(mods, **{module: copy}))
        _jit.dependency_stamp.cache_clear()
        _jit._source.cache_clear()

    before, loop_before = stamps()
    try:
        edit("teledelay.controllers.adaptive", "adaptive.py")
        after, loop_after = stamps()
        assert after["adaptive"] != before["adaptive"]
        assert after["pd-damping"] == before["pd-damping"]
        assert loop_after == loop_before
        monkeypatch.undo()
        edit("teledelay.plants.rigid", "rigid.py")  # both run on the rigid arms
        after, loop_after = stamps()
        assert after["adaptive"] != before["adaptive"] and after["pd-damping"] != \
            before["pd-damping"] and loop_after == loop_before
        monkeypatch.undo()
        edit("teledelay.channel.delay", "delay.py")  # the schedule's own: every loop
        after, loop_after = stamps()
        assert loop_after != loop_before
    finally:
        _jit.dependency_stamp.cache_clear()
        _jit._source.cache_clear()


def test_the_keyed_loop_has_a_cache_folder_of_its_own():
    """The loop's stamp is not its module's: in the module's folder, the two current
    versions removed each other once neither had been written for 14 days (every
    compiled loop lost, and compiled again without a word)."""
    import pathlib

    from teledelay import schedule

    loop = pathlib.Path(schedule.run_samples._cache._cache_path)
    plain = pathlib.Path(schedule.record_sample._cache._cache_path)
    assert loop.parent.name == "run_samples" and loop.parent.parent == plain.parent
    assert loop.name != plain.name  # two stamps, two folders


def test_a_signature_with_a_type_from_outside_the_package_is_never_cached():
    import collections

    from teledelay import schedule
    from teledelay.simulation import Simulator

    inside = [numba.typeof(a) for a in Simulator(
        "paper-fig3", overrides={"simulation.duration": 0.01})._arguments(1)]
    assert not _jit.foreign_types(inside)
    Outside = collections.namedtuple("Outside", ["a"])
    Outside.__module__ = "my_lab_controller"
    outside = inside + [numba.typeof(Outside(1.0))]
    assert _jit.foreign_types(outside)
    cache = schedule.run_samples._cache
    assert cache.load_overload(tuple(outside), None) is None  # not even looked up

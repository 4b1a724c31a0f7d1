"""The compiled-kernel rules of ``docs/kernels.md``, checked on the sources.

A kernel compiled without numba's runtime (``_jit.kernel``, ``_jit.inline_kernel``)
must return no array, alone or in a tuple: the array would come back without a
reference of its own. Reading every ``return`` of every such kernel of the package
(MuJoCo's plant and the live modules included, whether or not their extra is
installed) takes milliseconds, where the check of the compiled types (the walk of
``tests/test_jit_cache.py``, behind the ``slow`` marker) compiles every kernel from an
empty cache (ten minutes on a loaded two-core machine).

What is a scalar here: a constant (``np.nan`` too), a comparison, arithmetic (an array
expression allocates, so it cannot compile without the runtime), a conditional of
scalars, a ``math``/``abs``/``min``/``max``/``int``/``float`` call on scalars; an element subscript
``a[i]``, ``a[i, j]`` (no slice: taken to index every axis, which the types check
confirms); the result of another kernel (whose returns are checked in turn); a local
name whose every assignment is one of these, or a loop index; an argument that is
never indexed, sliced or read as an object (it is a number).
"""

import ast
import pathlib

import teledelay

PACKAGE = pathlib.Path(teledelay.__file__).resolve().parent
NO_RUNTIME = {"kernel", "inline_kernel", "loop_kernel"}
SCALAR_CALLS = {"abs", "int", "float", "min", "max", "len", "bool", "round", "range"}


def _decorator_name(node):
    if isinstance(node, ast.Call):  # @loop_kernel(keyed_by=...)
        return _decorator_name(node.func)
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):
        return node.attr
    return None


def _kernels():
    """``{(file, name): FunctionDef}`` of every kernel compiled without the runtime:
    decorated, or wrapped by a call (``inline_kernel(f)``) at module level."""
    found = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        tree = ast.parse(path.read_text())
        functions = {n.name: n for n in tree.body if isinstance(n, ast.FunctionDef)}
        for fn in functions.values():
            if NO_RUNTIME & {_decorator_name(d) for d in fn.decorator_list}:
                found[(path.relative_to(PACKAGE).as_posix(), fn.name)] = fn
        for node in ast.walk(tree):
            if (isinstance(node, ast.Call) and _decorator_name(node.func) in NO_RUNTIME
                    and node.args and isinstance(node.args[0], ast.Name)
                    and node.args[0].id in functions):
                found[(path.relative_to(PACKAGE).as_posix(), node.args[0].id)] = \
                    functions[node.args[0].id]
    return found


KERNELS = _kernels()
KERNEL_NAMES = {name for _, name in KERNELS}


class _Function:
    """What one kernel's body says about its names."""

    def __init__(self, fn):
        self.fn = fn
        self.params = {a.arg for a in fn.args.args}
        self.assigned = {}
        self.loop_names = set()
        self.object_like = set()  # names indexed, sliced or read as objects
        for node in ast.walk(fn):
            if isinstance(node, ast.Assign):
                for target in node.targets:
                    self._bind(target, node.value)
            elif isinstance(node, ast.AugAssign) and isinstance(node.target, ast.Name):
                self.assigned.setdefault(node.target.id, []).append(node.value)
            elif isinstance(node, ast.For):
                for name in ast.walk(node.target):
                    if isinstance(name, ast.Name):
                        self.loop_names.add(name.id)
            elif isinstance(node, (ast.Subscript, ast.Attribute)) and isinstance(node.value,
                                                                                 ast.Name):
                self.object_like.add(node.value.id)

    def _bind(self, target, value):
        if isinstance(target, ast.Name):
            self.assigned.setdefault(target.id, []).append(value)
        elif isinstance(target, ast.Tuple):
            for t in target.elts:  # unpacking a call: each element of a kernel's result
                self._bind(t, value if not isinstance(value, ast.Tuple) else
                           value.elts[target.elts.index(t)])

    def scalar(self, node, seen=()):
        if isinstance(node, ast.Constant):
            return True
        if isinstance(node, (ast.Compare, ast.BoolOp)):
            return True
        if isinstance(node, (ast.UnaryOp, ast.BinOp)):
            return True  # arithmetic on arrays allocates: it cannot compile without the runtime
        if isinstance(node, ast.Attribute):  # np.nan, math.pi; a field may be an array
            return (isinstance(node.value, ast.Name) and node.value.id in ("np", "math")
                    and node.attr in ("nan", "inf", "pi", "e"))
        if isinstance(node, ast.IfExp):
            return self.scalar(node.body, seen) and self.scalar(node.orelse, seen)
        if isinstance(node, ast.Subscript):
            index = node.slice.elts if isinstance(node.slice, ast.Tuple) else [node.slice]
            return not any(isinstance(i, ast.Slice) for i in index)
        if isinstance(node, ast.Call):
            func = node.func
            if isinstance(func, ast.Attribute) and isinstance(func.value, ast.Name) \
                    and func.value.id == "math":
                return True
            name = _decorator_name(func)
            if isinstance(func, ast.Name) and name in SCALAR_CALLS:
                return all(self.scalar(a, seen) for a in node.args)
            return name in KERNEL_NAMES  # another kernel: its returns are checked too
        if isinstance(node, ast.Name):
            name = node.id
            if name in seen:
                return True  # a name defined from itself (acc = acc + ...): its other uses
            if name in self.loop_names and name not in self.assigned:
                return True
            if name in self.params:
                return name not in self.object_like and name not in self.assigned
            values = self.assigned.get(name)
            return bool(values) and all(self.scalar(v, seen + (name,)) for v in values)
        return False

    def offending_returns(self):
        out = []
        for node in ast.walk(self.fn):
            if isinstance(node, ast.Return) and node.value is not None:
                values = node.value.elts if isinstance(node.value, ast.Tuple) else [node.value]
                out += [ast.unparse(v) for v in values if not self.scalar(v)]
        return out


def test_no_kernel_compiled_without_the_runtime_returns_an_array():
    found = {f"{path}:{name}": bad for (path, name), fn in KERNELS.items()
             if (bad := _Function(fn).offending_returns())}
    assert found == {}
    files = {path for path, _ in KERNELS}
    # every kernel module, the optional ones included
    assert {"schedule.py", "plants/rigid.py", "plants/mujoco.py", "channel/delay.py",
            "controllers/adaptive.py", "models/chain.py"} <= files
    assert ("schedule.py", "run_samples") in KERNELS
    assert len(KERNELS) > 100


def _offending(source):
    tree = ast.parse(source)
    return _Function(tree.body[0]).offending_returns()


def test_the_check_sees_an_array_returned():
    """The rule would fail on the ways an array can be returned."""
    assert _offending("def f(a, b):\n    return a[1:]\n") == ["a[1:]"]
    assert _offending("def f(a):\n    x = a.q\n    return x\n") == ["x"]
    assert _offending("def f(a, k):\n    a[0] = 1.0\n    return k, a\n") == ["a"]
    assert _offending("def f(s):\n    return s.tau\n") == ["s.tau"]
    assert _offending("def f(a):\n    return np.zeros(3)\n") == ["np.zeros(3)"]
    # and passes the scalars the package returns
    assert _offending("def f(w, k, k1):\n    j = w.ctr[0] + k\n    for i in range(k1):\n"
                      "        j += i\n    return j, k1, math.sqrt(j), i\n") == []

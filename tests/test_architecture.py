"""The package's module structure: no private name crosses a module, no import circle.

Read from the sources (every ``import`` statement, at module level and inside
functions), so it runs in milliseconds and sees code paths no test executes.
"""

import ast
import pathlib

import teledelay

PACKAGE = pathlib.Path(teledelay.__file__).resolve().parent


def _name(path):
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


MODULES = {_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def _imports(module):
    """``(line, target module, imported name or None)`` of every import statement."""
    path = MODULES[module]
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name, None
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - (node.level - 1)]
                prefix = ".".join(base + ([node.module] if node.module else []))
            else:
                prefix = node.module or ""
            for alias in node.names:
                full = f"{prefix}.{alias.name}"
                if full in MODULES:
                    yield node.lineno, full, None
                else:
                    yield node.lineno, prefix, alias.name


def _module_aliases(module):
    """Names under which ``module`` binds other package modules (``import x as y``,
    ``from . import y``)."""
    path = MODULES[module]
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    out = {}
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.level:
            base = package.split(".")
            base = base[:len(base) - (node.level - 1)]
            prefix = ".".join(base + ([node.module] if node.module else []))
            for alias in node.names:
                if f"{prefix}.{alias.name}" in MODULES:
                    out[alias.asname or alias.name] = f"{prefix}.{alias.name}"
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name in MODULES and alias.asname:
                    out[alias.asname] = alias.name
    return out


def test_no_module_imports_a_private_name_of_another():
    found = [f"{module}:{line} imports {name} from {target}"
             for module in MODULES for line, target, name in _imports(module)
             if target in MODULES and target != module and name and name.startswith("_")
             and not name.startswith("__")]
    assert found == []


def test_no_module_reads_a_private_attribute_of_another_package_module():
    found = []
    for module in MODULES:
        aliases = _module_aliases(module)
        for node in ast.walk(ast.parse(MODULES[module].read_text())):
            if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                    and node.value.id in aliases and node.attr.startswith("_")
                    and not node.attr.startswith("__")):
                found.append(f"{module}:{node.lineno} reads {aliases[node.value.id]}.{node.attr}")
    assert found == []


def test_the_modules_import_each_other_without_a_circle():
    """Tarjan's strongly connected components of the import graph (imports inside
    functions included: a circle broken only by importing late is still a circle)."""
    edges = {m: sorted({t for _, t, _ in _imports(m) if t in MODULES and t != m})
             for m in MODULES}
    index, low, stack, on_stack, circles = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in edges[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                circles.append(sorted(component))

    for v in MODULES:
        if v not in index:
            visit(v)
    assert circles == []
    assert len(MODULES) > 60 and "teledelay.schedule" in edges["teledelay.simulation"]

"""The install extras: which module each brings, whether it is here, how to get it.

The core install (``pip install teledelay``, or ``pip install .`` from a clone) runs the
paper's arms; the extras bring what some scenarios and commands need. Every message
that asks for an extra takes its wording from :func:`install_hint`, so that it names
both ways to install (from the package index, and from a clone, where the package
name means nothing to pip).
"""

import importlib.util

__all__ = ["EXTRA_MODULES", "importable", "install_hint", "scenario_extras"]

EXTRA_MODULES = {  # extra -> the module whose presence says it is installed
    "robots": "pinocchio",
    "mujoco": "mujoco",
    "sweep": "pyarrow",
}


def importable(module):
    """Whether ``module`` can be imported here, without importing it."""
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):  # a module set to None in sys.modules, or broken
        return False


def install_hint(extra):
    """``pip install 'teledelay[EXTRA]'`` and the form that works from a clone."""
    return f"pip install 'teledelay[{extra}]', or pip install '.[{extra}]' from a clone"


def scenario_extras(tables):
    """The extras a scenario's raw TOML tables need, without resolving it: ``robots``
    for an arm read from a URDF (pinocchio parses it), ``mujoco`` for the MuJoCo slave."""
    needed = []
    if any(tables.get(side, {}).get("model") == "urdf" for side in ("master", "slave")):
        needed.append("robots")
    if tables.get("slave", {}).get("engine") == "mujoco":
        needed.append("mujoco")
    return needed

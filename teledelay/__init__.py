"""teledelay: force-reflecting teleoperation under communication delay and model uncertainty.

Implements the adaptive explicit-delay-compensation framework of K. Abidi, Y. Yildiz,
B. E. Korpe, "Explicit time-delay compensation in teleoperation: An adaptive control
approach", Int. J. Robust Nonlinear Control 26 (2016) 3388-3403, with baselines.

>>> import teledelay
>>> result = teledelay.simulate("paper-fig3", overrides={"simulation.duration": 0.5})
>>> result.stable
True
"""

__version__ = "0.1.0"

# Public names, imported on first use: ``import teledelay`` (and so every command, whose
# module is inside the package) loads numba, SciPy and the kernels only when a name that
# needs them is used (``teledelay --help`` needs none of them).
_PUBLIC = {
    "simulate": "simulation", "Simulator": "simulation", "controller_halves": "simulation",
    "TRACE_COLUMNS": "simulation", "simulate_many": "batch", "CaseError": "batch",
    "ControllerHalf": "controllers.base", "Measurements": "controllers.base",
    "Command": "controllers.base", "ScenarioError": "keys", "TwoLinkArm": "models.arm",
    "SerialArm": "models.urdf", "Result": "result", "load_scenario": "scenario",
}

__all__ = ["simulate", "Simulator", "simulate_many", "CaseError", "controller_halves",
           "ControllerHalf", "Measurements", "Command", "TwoLinkArm", "SerialArm", "Result",
           "ScenarioError", "load_scenario", "TRACE_COLUMNS", "__version__"]


def __getattr__(name):
    import importlib
    import importlib.util

    module = _PUBLIC.get(name)
    if module is None:  # a subpackage or module (teledelay.controllers), imported on use
        if not name.startswith("__") and importlib.util.find_spec(f"{__name__}.{name}"):
            return importlib.import_module(f".{name}", __name__)
        raise AttributeError(f"module 'teledelay' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value  # once
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))

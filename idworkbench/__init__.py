"""idworkbench: model, compare, diagnose and control active isolation and suspension systems.

Start here::

    import idworkbench as iw
    model = iw.load_model("quad2005")          # a built-in name or a path to a .toml file
    mech = iw.linearize(model)                 # equilibrium, stiffness, state space
    print(mech.equilibrium, mech.modes())
    sys = mech.statespace()                    # python-control StateSpace, named signals
    system = iw.build(model)                   # with sensors, actuators and control laws
"""

from __future__ import annotations

import importlib

# name -> the module that defines it; each imported on first use (PEP 562), so that
# `import idworkbench` and the command line's help need no numerical library
_WHERE = {
    "TransferData": "data.measurement", "load_measurement": "data.files",
    "ModelError": "errors", "WorkbenchError": "errors",
    "Comparison": "fitting.compare", "compare": "fitting.compare",
    "Diagnosis": "fitting.diagnose", "diagnose": "fitting.diagnose", "fit": "fitting.diagnose",
    "fit_effects": "fitting.diagnose",
    "LoopResult": "fitting.loop", "run_loop": "fitting.loop",
    "DESIGN": "model.elements", "Blade": "model.elements", "GeneralSpring": "model.elements",
    "Stage": "model.elements", "Wire": "model.elements",
    "Model": "model.model",
    "builtin_names": "model.modelfile", "load_model": "model.modelfile", "read_model": "model.modelfile",
    "save_model": "model.modelfile", "write_model": "model.modelfile",
    "freeze_design": "physics.assembly",
    "Equilibrium": "physics.equilibrium", "EquilibriumError": "physics.equilibrium",
    "Mechanics": "physics.mechanics", "Signal": "physics.mechanics", "linearize": "physics.mechanics",
    "Modes": "physics.modes",
    "System": "system.signals", "build": "system.signals",
}
_SUBMODULES = {"builtin": ".builtin", "modelfile": ".model.modelfile"}   # modules by their short names
__all__ = [*_SUBMODULES, *_WHERE]


def __getattr__(name: str):
    if name in _WHERE:
        value = getattr(importlib.import_module(f".{_WHERE[name]}", __name__), name)
    elif name in _SUBMODULES:
        value = importlib.import_module(_SUBMODULES[name], __name__)
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value                  # found once: later lookups do not come here
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))

"""idworkbench: model, compare, diagnose and control active isolation and suspension systems.

Start here::

    import idworkbench as iw
    model = iw.load_model("quad2005")          # a built-in name or a path to a .toml file
    mech = iw.linearize(model)                 # equilibrium, stiffness, state space
    print(mech.equilibrium, mech.modes)
    sys = mech.statespace()                    # python-control StateSpace, named signals
    system = iw.build(model)                   # with sensors, actuators and control laws
"""

from .elements import DESIGN, Blade, GeneralSpring, Stage, Wire
from .equilibrium import Equilibrium, EquilibriumError
from .errors import ModelError
from .linear import Mechanics, Signal, linearize
from .mechanics import assemble, freeze_design
from .model import Model
from . import modelfile
from .modelfile import builtin_names, load_model, read_model, save_model, write_model
from .modes import Modes
from .signals import System, build

__all__ = [
    "DESIGN", "Blade", "GeneralSpring", "Stage", "Wire", "Equilibrium", "EquilibriumError",
    "ModelError", "Mechanics", "Signal", "linearize", "assemble", "freeze_design", "Model",
    "builtin_names", "load_model", "read_model", "save_model", "write_model", "Modes",
    "System", "build",
]

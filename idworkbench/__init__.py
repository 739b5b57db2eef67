"""idworkbench: model, compare, diagnose and control active isolation and suspension systems.

Start here::

    import idworkbench as iw
    model = iw.load_model("quad2005")          # a built-in name or a path to a .toml file
    mech = iw.linearize(model)                 # equilibrium, stiffness, state space
    print(mech.equilibrium, mech.modes)
    sys = mech.statespace()                    # python-control StateSpace, named signals
    system = iw.build(model)                   # with sensors, actuators and control laws
"""

from .model.elements import DESIGN, Blade, GeneralSpring, Stage, Wire
from .physics.equilibrium import Equilibrium, EquilibriumError
from .errors import ModelError
from .physics.mechanics import Mechanics, Signal, linearize
from .physics.assembly import assemble, freeze_design
from .model.model import Model
from .model import modelfile
from .model.modelfile import builtin_names, load_model, read_model, save_model, write_model
from .physics.modes import Modes
from .system.signals import System, build

__all__ = [
    "DESIGN", "Blade", "GeneralSpring", "Stage", "Wire", "Equilibrium", "EquilibriumError",
    "ModelError", "Mechanics", "Signal", "linearize", "assemble", "freeze_design", "Model",
    "builtin_names", "load_model", "read_model", "save_model", "write_model", "Modes",
    "System", "build",
]

"""idworkbench: model, compare, diagnose and control active isolation and suspension systems.

Start here::

    import idworkbench as iw
    model = iw.load_model("quad2005")          # a built-in name or a path to a .toml file
    mech = iw.linearize(model)                 # equilibrium, stiffness, state space
    print(mech.equilibrium, mech.modes())
    sys = mech.statespace()                    # python-control StateSpace, named signals
    system = iw.build(model)                   # with sensors, actuators and control laws
"""

from . import builtin
from .data.measurement import TransferData
from .errors import ModelError, WorkbenchError
from .fitting.compare import Comparison, compare
from .fitting.diagnose import Diagnosis, diagnose, fit, fit_effects
from .fitting.loop import LoopResult, run_loop
from .model import modelfile
from .model.elements import DESIGN, Blade, GeneralSpring, Stage, Wire
from .model.model import Model
from .model.modelfile import builtin_names, load_model, read_model, save_model, write_model
from .physics.assembly import freeze_design
from .physics.equilibrium import Equilibrium, EquilibriumError
from .physics.mechanics import Mechanics, Signal, linearize
from .physics.modes import Modes
from .system.signals import System, build

__all__ = [
    "builtin", "TransferData", "ModelError", "WorkbenchError", "Comparison", "compare", "Diagnosis",
    "diagnose", "fit", "fit_effects", "LoopResult", "run_loop", "modelfile", "DESIGN", "Blade", "GeneralSpring", "Stage", "Wire",
    "Model", "builtin_names", "load_model", "read_model", "save_model", "write_model", "freeze_design",
    "Equilibrium", "EquilibriumError", "Mechanics", "Signal", "linearize", "Modes", "System", "build",
]

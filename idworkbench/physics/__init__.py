"""The physics of a model: the assembly of bodies and springs, the static
equilibrium (Newton iteration), the linearized mechanics and its modes."""

from .assembly import Assembly, assemble, freeze_design
from .equilibrium import Equilibrium, EquilibriumError
from .mechanics import Mechanics, Signal, linearize
from .modes import Modes

"""The model and its file format: the seed's five structures (stages, springs,
sensors, actuators, control laws) with banks, named parameters and expressions,
read from and written to TOML."""

from .elements import DESIGN, Actuator, Bank, Blade, Blend, Correction, GeneralSpring, Loop, Sensor, Stage, Wire
from .filters import Filter, StateSpaceFilter
from .model import Model
from .modelfile import builtin_names, load_model, read_model, save_model, write_model

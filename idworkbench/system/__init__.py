"""The system: the mechanics with its sensors, actuators, banks, blends and control
laws as one state space with named signals, and its frequency responses."""

from .freqresp import frequency_response
from .signals import System, build

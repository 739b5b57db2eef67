"""The system: the mechanics with its sensors, actuators, banks, blends and control
laws as one state space with named signals, and its frequency responses."""

"""The model and its file format: the seed's five structures (stages, springs,
sensors, actuators, control laws) with banks, named parameters and expressions,
read from and written to TOML."""

"""The physics of a model: the assembly of bodies and springs, the static
equilibrium (Newton iteration), the linearized mechanics and its modes."""

"""Static equilibrium by Newton iteration with a numerically perturbed stiffness matrix.

This is the seed's method: start at the design position, compute the net force and
torque on each stage, linearize there, step to where the linearized forces balance,
and repeat. The stiffness is the derivative of the generalized forces with respect to
the coordinates, found by perturbing each coordinate. The perturbation is taken along
the imaginary axis (the complex-step derivative, Squire & Trapp 1998): dQ/dq =
Im Q(q + i h) / h has no subtractive cancellation, so with h = 1e-30 it is exact to
rounding, and the geometric stiffness of the static loads (the pendulum restoring
forces) comes with it automatically.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import WorkbenchError
from .assembly import Assembly, Configuration
from .rotations import rotation_vector

COMPLEX_STEP = 1e-30
ROUNDING_LIMIT = 1e-6    # of the weight: a rounding floor above it cannot tell equilibrium apart


class EquilibriumError(WorkbenchError):
    """The Newton iteration did not converge; the message lists the residual per stage."""


@dataclass(frozen=True)
class Equilibrium:
    """The equilibrium configuration and how it was found."""

    configuration: Configuration
    iterations: int
    history: list[float]              # largest residual before each step, N or N m
    residual_force: dict[str, float]  # per free stage, N
    residual_torque: dict[str, float]  # per free stage, N m
    displacement: dict[str, np.ndarray]  # per free stage: COM translation (m), rotation (rad)
    stiffness: np.ndarray = field(repr=False)  # K over all coordinates at this configuration

    @property
    def max_residual(self) -> float:
        return max([*self.residual_force.values(), *self.residual_torque.values(), 0.0])

    def to_dict(self) -> dict:
        return {"iterations": self.iterations, "max_residual": self.max_residual, "history": list(self.history)}

    def __str__(self) -> str:
        lines = [f"equilibrium in {self.iterations} Newton iteration(s), "
                 f"max residual {self.max_residual:.3g} (N, N m)"]
        for stage, d in self.displacement.items():
            lines.append(f"  {stage:>12}: moved x,y,z = {_fmt(d[:3])} m, "
                         f"roll,pitch,yaw = {_fmt(d[3:])} rad")
        return "\n".join(lines)


def _fmt(v) -> str:
    return "(" + ", ".join(f"{x:+.3e}" for x in v) + ")"


def stiffness(assembly: Assembly, c: Configuration, *, taut: bool = False) -> np.ndarray:
    """K[i, j] = -dQ_i / dq_j over all coordinates (free, fixed and blade tips).
    ``taut``: count slack wires as taut (for Newton steps, see Assembly.forces)."""
    n = assembly.ndof
    perturbed = c.moved(1j * COMPLEX_STEP * np.eye(n), assembly.nbody)
    q = assembly.forces(perturbed, taut=taut)   # row j: forces with coordinate j perturbed
    return -q.imag.T / COMPLEX_STEP


def solve_equilibrium(assembly: Assembly, *, max_iterations: int = 30,
                      tolerance: float = 1e-10) -> Equilibrium:
    """Newton iteration from the design position.

    Converged when every residual force is below ``tolerance`` times the total weight
    of the free stages (every torque below that times 1 m), or below the rounding
    floor of the force computation, ~10 eps |K| times the size of the model, which is
    higher for very stiff springs. Raises EquilibriumError listing the residual force
    and torque per stage otherwise.
    """
    unknown = assembly.dof_kinds() != "fixed"
    weight = float(np.sum(assembly.mass[~assembly.fixed]) * assembly.gravity) or 1.0
    size = max(1.0, float(np.max(np.abs(assembly.design_com))))
    c = assembly.design_configuration()
    history = []
    for iteration in range(max_iterations + 1):
        forces = assembly.forces(c)
        residual = forces[unknown]
        k_taut = stiffness(assembly, c, taut=True)
        floor = 10 * np.finfo(float).eps * np.max(np.abs(k_taut)) * size
        if floor > ROUNDING_LIMIT * weight:
            raise EquilibriumError(f"the forces cannot be resolved: their rounding ({floor:.3g} N) exceeds "
                                   f"{ROUNDING_LIMIT:g} of the weight ({weight:.3g} N); stiffnesses or positions "
                                   "are out of scale")
        limit = max(tolerance * weight, floor)
        history.append(_largest_residual(assembly, forces))
        if history[-1] <= limit:
            return _held(_report(assembly, c, iteration, history, stiffness(assembly, c)), size)
        if iteration == max_iterations:
            break
        try:
            step, *_ = np.linalg.lstsq(k_taut[np.ix_(unknown, unknown)], residual, rcond=1e-13)
        except np.linalg.LinAlgError as err:
            raise EquilibriumError(f"the Newton step cannot be solved ({err}) at iteration {iteration}: "
                                   "the stiffness is not finite") from None
        dq = np.zeros(assembly.ndof)
        dq[unknown] = step
        c = _line_search(assembly, c, dq, residual, unknown)
    report = _report(assembly, c, max_iterations, history, stiffness(assembly, c))
    rows = "\n".join(f"  {s:>12}: force {report.residual_force[s]:.3e} N, "
                     f"torque {report.residual_torque[s]:.3e} N m" for s in report.residual_force)
    raise EquilibriumError(f"static equilibrium not found in {max_iterations} Newton iterations "
                           f"(tolerance {limit:.3e} N); residual per stage:\n{rows}")


def _held(equilibrium: Equilibrium, size: float) -> Equilibrium:
    """The equilibrium, if every stage hangs within the model's size (its largest
    design coordinate, at least 1 m) of where it was designed: a stage that sags
    further is not held by its springs (a model had been accepted with a 24.5 km sag)."""
    for stage, d in equilibrium.displacement.items():
        sag = float(np.linalg.norm(d[:3]))
        if sag > size:
            raise EquilibriumError(f"stage '{stage}' hangs {sag:.3g} m from its design position, beyond the "
                                   f"model's size ({size:.3g} m): its springs do not hold it (too soft, or a "
                                   "value in the wrong unit)")
    return equilibrium


def _line_search(a: Assembly, c: Configuration, dq: np.ndarray, residual: np.ndarray,
                 unknown: np.ndarray) -> Configuration:
    """The Newton step, halved until the potential energy falls enough (Armijo) or the
    residual shrinks.

    Wires that go slack make the forces non-smooth, and a full step can overshoot into
    a slack state; the energy is the merit function that keeps such steps honest. Close
    to the solution the energy change is below its rounding, and the residual decides.
    Near an unstable equilibrium (inverted pendulum) the step does not descend the
    energy, and is taken whole, as plain Newton would."""
    slope = -float(residual @ dq[unknown])        # dV/d(alpha) at alpha = 0
    if slope >= 0:
        return c.moved(dq, a.nbody)
    start, start_residual = float(a.energy(c)), np.linalg.norm(residual)
    alpha = 1.0
    while True:
        trial = c.moved(alpha * dq, a.nbody)
        if (float(a.energy(trial)) <= start + 1e-4 * alpha * slope
                or np.linalg.norm(a.forces(trial)[unknown]) < 0.5 * start_residual or alpha < 1e-4):
            return trial
        alpha /= 2


def _largest_residual(a: Assembly, forces: np.ndarray) -> float:
    """The largest residual force or torque (vector norms per stage) or tip force."""
    body = forces[: 6 * a.nbody].reshape(a.nbody, 6)[~a.fixed]
    parts = [np.linalg.norm(body[:, :3], axis=1), np.linalg.norm(body[:, 3:], axis=1),
             np.abs(forces[6 * a.nbody:])]
    return float(max(np.max(p, initial=0.0) for p in parts))


def _report(a: Assembly, c: Configuration, iterations: int, history: list[float],
            k_all: np.ndarray) -> Equilibrium:
    q = a.forces(c)[: 6 * a.nbody].reshape(a.nbody, 6)
    free = [i for i in range(a.nbody) if not a.fixed[i]]
    names = [a.body_names[i] for i in free]
    return Equilibrium(
        c, iterations, history,
        {n: float(np.linalg.norm(q[i, :3])) for n, i in zip(names, free)},
        {n: float(np.linalg.norm(q[i, 3:])) for n, i in zip(names, free)},
        {n: np.concatenate([c.r[i] - a.design_com[i], rotation_vector(c.R[i])]) for n, i in zip(names, free)},
        k_all)

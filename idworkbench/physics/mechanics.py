"""The linearized mechanical model at static equilibrium, and its state-space form.

Equations of motion of the free DOFs q (COM translations, m; rotations, rad) driven by
the motion g of the fixed bodies and generalized forces F::

    M q'' + C q' + K q = -K_fg g - C_fg g' + F

Blade tips are massless: their coordinates are removed by static condensation of the
stiffness (and by the same transformation, Guyan reduction, of the damping).
A structural loss angle is represented by modal viscous damping on the stage
coordinates, eta_r * omega_r per mode with eta_r the mode's share of lossy elastic
energy: it matches the loss at each resonance and, unlike a viscous damper to the
ground, keeps the high-frequency isolation slope.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import control
import numpy as np
import scipy.linalg

from ..model.elements import DOF6
from ..model.model import Model, Numbers
from .assembly import Assembly, assemble, transducer_patterns
from .equilibrium import Equilibrium, solve_equilibrium
from .modes import Modes, modal_analysis

ROTATIONS = set(DOF6[3:])


@dataclass(frozen=True)
class Signal:
    """A named input or output of a state-space model, with its SI unit."""

    name: str
    unit: str
    description: str

    def __str__(self) -> str:
        return f"{self.name:<28} [{self.unit}]  {self.description}"


@dataclass(frozen=True)
class Mechanics:
    """Mass, damping and stiffness of the free DOFs and their coupling to fixed bodies."""

    model: Model
    assembly: Assembly
    equilibrium: Equilibrium
    dofs: list[str]            # free DOFs, "stage.dof"
    ground_dofs: list[str]     # DOFs of the fixed bodies, inputs
    mass: np.ndarray           # M, (nf, nf), kg and kg m^2
    stiffness: np.ndarray      # K, (nf, nf)
    damping: np.ndarray        # C, (nf, nf): viscous plus modal-equivalent structural
    loss_stiffness: np.ndarray  # sum of loss_angle * elastic stiffness, (nf, nf)
    coupling_stiffness: np.ndarray   # [K_fg; K_gg] rows free then fixed, (nf + ng, ng)
    coupling_damping: np.ndarray     # [C_fg; C_gg]
    reaction_stiffness: np.ndarray   # K_gf, (ng, nf)
    reaction_damping: np.ndarray     # C_gf
    stiffness_asymmetry: float       # |K - K'| / |K|, zero at an exact equilibrium
    transducers: dict[str, np.ndarray]  # sensor / actuator patterns over free then fixed DOFs

    def modes(self) -> Modes:
        """The mechanical modes (undamped, with first-order damping ratios)."""
        return self._modes

    @cached_property
    def _modes(self) -> Modes:
        return modal_analysis(self.mass, self.stiffness, self.damping, self.dofs)

    def signals(self) -> tuple[list[Signal], list[Signal]]:
        """The named inputs and outputs of :meth:`statespace`.

        Names join stage, DOF and kind with '_' (``structure_x``, ``tst_pitch_force``):
        python-control looks signals up by identifier, so they cannot contain dots."""
        def unit(dof, kind):
            rot = dof.split(".")[-1] in ROTATIONS
            return {"motion": "rad" if rot else "m", "force": "N m" if rot else "N"}[kind]

        def name(dof, *suffix):
            return "_".join([*dof.split("."), *suffix])

        inputs = ([Signal(name(d), unit(d, "motion"), "motion of a fixed body") for d in self.ground_dofs]
                  + [Signal(name(d, "force"), unit(d, "force"), "generalized force on a stage DOF")
                     for d in self.dofs])
        outputs = ([Signal(name(d), unit(d, "motion"), "stage motion (COM translation, rotation)")
                    for d in self.dofs]
                   + [Signal(name(d, "force"), unit(d, "force"), "force the system exerts on a fixed body")
                      for d in self.ground_dofs])
        return inputs, outputs

    def statespace(self) -> control.StateSpace:
        """States: positions then velocities of the free DOFs. Inputs: motion of the fixed
        bodies, then forces on the free DOFs. Outputs: stage positions, then the force on
        each fixed body (without the part C_gg g', a pure derivative of the input)."""
        n, ng = len(self.dofs), len(self.ground_dofs)
        minv = np.linalg.inv(self.mass)
        k_fg, c_fg = self.coupling_stiffness[:n], self.coupling_damping[:n]
        k_gg = self.coupling_stiffness[n:]
        # With dampers to a fixed body the velocity state is v' = q' + M^-1 C_fg g, so
        # that the ground's velocity never appears (it would make B improper).
        e = minv @ c_fg
        a = np.block([[np.zeros((n, n)), np.eye(n)],
                      [-minv @ self.stiffness, -minv @ self.damping]])
        b = np.block([[-e, np.zeros((n, n))],
                      [minv @ (self.damping @ e - k_fg), minv]])
        c = np.block([[np.eye(n), np.zeros((n, n))],
                      [-self.reaction_stiffness, -self.reaction_damping]])
        d = np.block([[np.zeros((n, ng)), np.zeros((n, n))],
                      [self.reaction_damping @ e - k_gg, np.zeros((ng, n))]])
        inputs, outputs = self.signals()
        states = ([f"{q.replace('.', '_')}_position" for q in self.dofs]
                  + [f"{q.replace('.', '_')}_velocity" for q in self.dofs])
        return control.ss(a, b, c, d, inputs=[s.name for s in inputs],
                          outputs=[s.name for s in outputs], states=states, name=self.model.name)


def linearize(model: Model, numbers: Numbers | None = None) -> Mechanics:
    """Equilibrium, stiffness by perturbation, condensation: the linear mechanical model.
    ``numbers``: the model already evaluated, when the caller has it."""
    numbers = numbers or model.evaluate()
    assembly = assemble(numbers)
    eq = solve_equilibrium(assembly)
    c = eq.configuration
    loss_all, c_all = assembly.elastic_and_damping(c)
    patterns = transducer_patterns(numbers, assembly, c)
    for name, actuator in numbers.actuators.items():      # an actuator's own velocity damping
        c_all = c_all + actuator.damping * np.outer(patterns[name], patterns[name])
    kinds = assembly.dof_kinds()
    free, fixed, tips = (np.flatnonzero(kinds == k) for k in ("free", "fixed", "tip"))
    kept = np.concatenate([free, fixed])
    # The loss rides through the condensation as the imaginary part of the stiffness.
    k_red, c_red = _condense(eq.stiffness + 1j * loss_all, c_all, kept, tips)

    nf = len(free)
    k_ff = k_red.real[:nf, :nf]
    loss_ff = k_red.imag[:nf, :nf]
    mass = _mass_matrix(assembly, c.R)
    dof_names = assembly.dof_names
    return Mechanics(
        model=model, assembly=assembly, equilibrium=eq,
        dofs=[dof_names[i] for i in free], ground_dofs=[dof_names[i] for i in fixed],
        mass=mass, stiffness=k_ff, damping=c_red[:nf, :nf] + _structural_damping(mass, k_ff, loss_ff),
        loss_stiffness=loss_ff,
        coupling_stiffness=k_red.real[:, nf:], coupling_damping=c_red[:, nf:],
        reaction_stiffness=k_red.real[nf:, :nf], reaction_damping=c_red[nf:, :nf],
        stiffness_asymmetry=float(np.linalg.norm(k_ff - k_ff.T) / max(np.linalg.norm(k_ff), 1e-300)),
        # transducers act on stages only, so their patterns need no condensation
        transducers={n: p[kept] for n, p in patterns.items()})


def _condense(k: np.ndarray, c: np.ndarray, kept: np.ndarray, tips: np.ndarray):
    """Static condensation of the massless coordinates ``tips`` out of stiffness k (the
    Schur complement); the damping c is reduced by the same (Guyan) transformation."""
    if not len(tips):
        return k[np.ix_(kept, kept)], c[np.ix_(kept, kept)]
    tip_response = np.linalg.solve(k[np.ix_(tips, tips)], k[np.ix_(tips, kept)])
    k_red = k[np.ix_(kept, kept)] - k[np.ix_(kept, tips)] @ tip_response
    transform = np.vstack([np.eye(len(kept)), -tip_response.real])
    order = np.concatenate([kept, tips])
    return k_red, transform.T @ c[np.ix_(order, order)] @ transform


def _mass_matrix(a: Assembly, rotations: np.ndarray) -> np.ndarray:
    blocks = []
    for i in np.flatnonzero(~a.fixed):
        inertia = rotations[i] @ a.inertia[i] @ rotations[i].T     # world axes at equilibrium
        blocks.append(scipy.linalg.block_diag(a.mass[i] * np.eye(3), inertia))
    return scipy.linalg.block_diag(*blocks)


def _structural_damping(mass: np.ndarray, k: np.ndarray, loss: np.ndarray) -> np.ndarray:
    if not np.any(loss):
        return np.zeros_like(k)
    w2, phi = scipy.linalg.eigh(0.5 * (k + k.T), mass)
    omega = np.sqrt(np.clip(w2, 0.0, None))
    with np.errstate(divide="ignore", invalid="ignore"):
        eta = np.where(omega > 0, np.einsum("ir,ij,jr->r", phi, loss, phi) / w2, 0.0)
    mp = mass @ phi
    return mp @ np.diag(eta * omega) @ mp.T

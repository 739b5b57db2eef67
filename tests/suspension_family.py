"""Suspensions the workbench did not ship: quads and triples of other designs, drawn.

Each draw starts from a built-in damped suspension (quad2005_damped, or triple_small)
and changes its design widely, as another lab's suspension differs from ours:

- every stage's mass by 0.6-1.6 x; the top masses' inertias through their box
  dimensions, each 0.7-1.4 x (so that the moments stay those of a rigid body);
- every wire length and every blade's uncoupled frequency by 0.7-1.4 x (the wires
  re-cut for the design, as a new design would be);
- every damping loop's gain by 0.5-5 x (from lightly damped to the clusters of damped
  modes that strong damping of a light design gives);
- each output in its own unit (m, mm, um or nm; rad, mrad, urad or nrad), each drive
  in N or uN (and N m or uN m): channels decades apart.

Channels that are exactly zero by symmetry (the decoupled x/pitch, y/roll, z and yaw
blocks' cross terms) stay zero. Draws are log-uniform and reproducible from the seed.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

import idworkbench as iw

DOFS = ("x", "y", "z", "roll", "pitch", "yaw")
LOOP_DOFS = "LTVRPY"
KINDS = {   # built-in model: top-mass bank, its stages, blades, wires, stages with box inertias
    "quad": ("quad2005_damped", "m0", ("top", "uim", "pum", "tst"), "123", "1234", ("top", "uim")),
    "triple": ("triple_small", "m1", ("top", "mid", "opt"), "12", "123", ("top", "mid")),
}
LINEAR_UNITS = (1.0, 1e3, 1e6, 1e9)         # m, mm, um, nm (and rad, mrad, urad, nrad)
DRIVE_UNITS = (1.0, 1e-6)                   # drives in N (N m) or uN (uN m): newtons per unit


@dataclass(frozen=True)
class Design:
    """One drawn suspension: its model, drives, motions and the units of each."""

    seed: int
    kind: str
    model: iw.Model
    drives: list[str]
    motions: list[str]
    output_units: np.ndarray        # each motion's unit per metre (radian)
    drive_units: np.ndarray         # newtons (newton metres) per unit of each drive
    changes: dict

    def system(self):
        return iw.build(self.model)


@dataclass(frozen=True)
class Measured:
    """A simulated measurement of a design: noisy and true responses [f, motion, drive]
    in the design's units, the relative uncertainty, and the true closed-loop poles."""

    design: Design
    frequency_hz: np.ndarray
    response: np.ndarray
    truth: np.ndarray
    uncertainty: np.ndarray
    poles: np.ndarray               # every closed-loop pole in the upper half-plane (1/s)

    def modes(self, max_damping: float = 0.1):
        """(frequency Hz, damping) of the true modes in the band below ``max_damping``."""
        f, z = np.abs(self.poles) / (2 * np.pi), -self.poles.real / np.abs(self.poles)
        keep = (f > self.frequency_hz[0]) & (f < self.frequency_hz[-1]) & (z < max_damping)
        return f[keep], z[keep]

    def visible(self, frequency_hz: float, snr: float = 5.0) -> bool:
        """Whether the true mode at ``frequency_hz`` stands above the noise: its own term
        (residue over j w - lambda, and its conjugate) reaches ``snr`` times the noise
        of some point of some channel. A mode whose term nowhere does cannot be told from
        the noise by any method (the PUM bounce of a lightly lossy quad, damping 1e-8:
        its peak falls between the lines)."""
        return bool(self._term_snr(frequency_hz) >= snr)

    def _term_snr(self, frequency_hz: float) -> float:
        lam, shapes, participations = self._modal
        k = int(np.argmin(np.abs(np.abs(lam) / (2 * np.pi) - frequency_hz) + 1e9 * (lam.imag < 0)))
        residue = np.outer(shapes[:, k], participations[k])
        s = 2j * np.pi * self.frequency_hz[:, None, None]
        term = residue[None] / (s - lam[k]) + np.conj(residue)[None] / (s - np.conj(lam[k]))
        noise = self.uncertainty * np.maximum(np.abs(self.truth), 1e-300)
        peak = np.abs(self.truth).max(axis=0)
        signal = peak > 1e-9 * peak.max()           # exact zeros of symmetry are no channel
        return float(np.max(np.abs(term)[:, signal] / noise[:, signal]))

    def transfer_data(self) -> iw.TransferData:
        """The measurement in SI units (m or rad per N or N m), as a model is compared
        with: the uncertainty of the real and of the imaginary part each (the noise's
        complex standard deviation over the square root of 2); channels zero by
        symmetry unusable (infinite uncertainty)."""
        scale = self.design.output_units[None, :, None] * self.design.drive_units[None, None, :]
        peak = np.abs(self.truth).max(axis=0)
        uncertainty = np.where((peak > 1e-9 * peak.max())[None], self.uncertainty / np.sqrt(2), np.inf)
        return iw.TransferData(self.frequency_hz, self.response / scale, list(self.design.motions),
                               list(self.design.drives), uncertainty)

    @cached_property
    def _modal(self):
        """The closed loop's poles, and each one's shape at the motions and participation
        of the drives, in the design's units (built once per measurement)."""
        closed = self.design.system().closed_loop()
        ins = [list(closed.input_labels).index(d) for d in self.design.drives]
        outs = [list(closed.output_labels).index(m) for m in self.design.motions]
        lam, v = np.linalg.eig(closed.A)
        shapes = self.design.output_units[:, None] * (closed.C[outs] @ v)
        participations = np.linalg.solve(v, closed.B[:, ins]) * self.design.drive_units[None, :]
        return lam, shapes, participations


def _box(inertia, mass):
    """The box dimensions (m) of a body with these principal moments."""
    ix, iy, iz = (12 * np.asarray(inertia) / mass)
    return np.sqrt(np.maximum([(iy + iz - ix) / 2, (ix + iz - iy) / 2, (ix + iy - iz) / 2], 1e-8))


WIDE = {"mass": (0.6, 1.6), "box": (0.7, 1.4), "length": (0.7, 1.4), "blade": (0.7, 1.4), "loop": (0.5, 5.0)}


def as_built(off: float) -> dict[str, tuple[float, float]]:
    """Ranges of a production suspension against its own design model: every mass,
    box side, wire length and blade frequency within 1 +- ``off``; the damping loops
    as designed (their filters are digital, known exactly)."""
    return {**{k: (1 - off, 1 + off) for k in ("mass", "box", "length", "blade")}, "loop": (1.0, 1.0)}


def draw(seed: int, kind: str | None = None, ranges: dict[str, tuple[float, float]] = WIDE) -> Design:
    """A suspension of another design (see the module's docstring), its factors drawn
    log-uniform in ``ranges`` (:data:`WIDE`, or :func:`as_built`'s)."""
    rng = np.random.default_rng(seed)
    kind = kind or ("quad", "triple")[seed % 2]
    name, bank, stages, blades, links, boxes = KINDS[kind]
    base = iw.load_model(name)
    scale = lambda what: float(np.exp(rng.uniform(*np.log(ranges[what]))))
    p = lambda key: base.get(f"parameters.{key}")
    changes: dict[str, float] = {}
    masses = {st: p(f"m_{st}") * scale("mass") for st in stages if f"m_{st}" in base.parameters}
    for st, m in masses.items():
        changes[f"parameters.m_{st}"] = m
    for st in boxes:
        sides = _box([p(f"I_{st}_{a}") for a in "xyz"], p(f"m_{st}")) * [scale("box") for _ in range(3)]
        sq = sides ** 2
        for a, (j, k) in zip("xyz", ((1, 2), (0, 2), (0, 1))):
            changes[f"parameters.I_{st}_{a}"] = masses[st] * (sq[j] + sq[k]) / 12
    for k in links:
        changes[f"parameters.L{k}"] = p(f"L{k}") * scale("length")
    for k in blades:
        changes[f"parameters.f_blade{k}"] = p(f"f_blade{k}") * scale("blade")
    for d in LOOP_DOFS:
        changes[f"parameters.c_{d}"] = p(f"c_{d}") * scale("loop")
    model = base.with_values(changes, recut=True)
    drives = [f"{bank}_drive_{d}" for d in LOOP_DOFS]
    motions = [f"{st}_{d}" for st in stages for d in DOFS]
    output_units = rng.choice(LINEAR_UNITS, len(motions))
    drive_units = rng.choice(DRIVE_UNITS, len(drives))
    return Design(seed, kind, model, drives, motions, output_units, drive_units, changes)


def measure(design: Design, frequency_hz: np.ndarray, noise: float = 0.01, seed: int = 0) -> Measured:
    """The closed-loop response of every top-mass drive to every stage motion, in the
    design's units, with relative complex noise of standard deviation ``noise``."""
    system = design.system()
    truth = system.response(design.drives, design.motions, frequency_hz, closed=True)
    truth = design.output_units[None, :, None] * truth * design.drive_units[None, None, :]
    rng = np.random.default_rng(seed)
    draw_ = rng.standard_normal(truth.shape) + 1j * rng.standard_normal(truth.shape)
    noisy = truth * (1 + noise * draw_ / np.sqrt(2))
    lam = np.linalg.eigvals(system.closed_loop().A)
    return Measured(design, np.asarray(frequency_hz, float), noisy, truth, np.full(truth.shape, noise),
                    lam[lam.imag > 0])

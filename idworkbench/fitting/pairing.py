"""Identified modes against the physical model's modes: frequency and MAC at the sensors.

An identified mode's shape at the measured outputs is C v. A physical mode's shape
there is each sensor's geometry row (its pattern over the stage DOFs) applied to the
mode's DOF shape; a sensor's common dynamics (a geophone's s) scale every entry of a
mode alike, so they do not change the MAC. Modes of equal frequency (a symmetric
platform's x and y) span a plane in which any combination is a mode, so there the MAC
is taken against that plane: the share of the identified shape lying in it.

Outputs in different units (metres and radians, or stages decades apart in motion)
are put on one footing before the MAC by ``output_scale``, each output divided by its
scale (:func:`sysid.scaling.channel_scaling` of the data): unscaled, the largest
outputs decide the MAC alone. On the quad measured at all 24 stage motions the
top-mass x mode at 3.40 Hz agreed with its model by 0.37 in metres and radians (not
paired); scaled, by 0.99.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from sysid.subspace import Mode

from ..errors import WorkbenchError
from ..physics.modes import Modes
from ..system.signals import System


@dataclass(frozen=True)
class Pair:
    """A physical mode and the identified mode that matches it best (or none)."""

    model_hz: float
    model_damping: float
    dominant: str
    identified_hz: float | None
    identified_damping: float | None
    mac: float

    @property
    def frequency_error(self) -> float | None:
        return None if self.identified_hz is None else self.identified_hz / self.model_hz - 1

    def __str__(self) -> str:
        if self.identified_hz is None:
            return f"{self.model_hz:10.4g} Hz {self.dominant:>14}: not identified"
        return (f"{self.model_hz:10.4g} Hz {self.dominant:>14}: identified {self.identified_hz:10.4g} Hz "
                f"({self.frequency_error:+.2%}), zeta {self.model_damping:.3g} vs {self.identified_damping:.3g}, "
                f"MAC {self.mac:.3f}")


def sensor_shapes(system: System, modes: Modes, outputs: Sequence[str]) -> np.ndarray:
    """Mode shapes at the named outputs, sensors or a stage's motion (``top_x``):
    (outputs x modes), complex."""
    dofs = system.mechanics.dofs
    rows = np.zeros((len(outputs), len(dofs)))
    for k, o in enumerate(outputs):
        if o in system.sensors:
            rows[k] = system.sensors[o].pattern[:len(dofs)] * system.sensors[o].response.gain
            continue
        stage, _, dof = o.rpartition("_")
        if f"{stage}.{dof}" not in dofs:
            raise WorkbenchError(f"output {o!r} is neither a sensor nor a stage's motion", key="outputs",
                                 expected="sensor names or STAGE_DOF of a free stage (e.g. top_x)")
        rows[k, dofs.index(f"{stage}.{dof}")] = 1.0
    return rows @ modes.shapes


def pair_modes(system: System, identified: Sequence[Mode], outputs: Sequence[str], *,
               band_hz: tuple[float, float] | None = None, closed: bool = False,
               frequency_tolerance: float = 0.1, mac_threshold: float = 0.5,
               output_scale: np.ndarray | None = None) -> list[Pair]:
    """For each physical mode in the band, the identified mode within
    ``frequency_tolerance`` whose shape at the outputs agrees best (MAC), the shapes
    divided output by output by ``output_scale`` (in the outputs' units; None: as they
    are)."""
    modes = system.modes(closed=closed) if closed else system.mechanics.modes()
    scale = np.ones(len(outputs)) if output_scale is None else np.asarray(output_scale, float)
    shapes = sensor_shapes(system, modes, outputs) / scale[:, None]
    pairs = []
    for r in range(len(modes)):
        f = float(modes.frequency_hz[r])
        if "." not in modes.dominant[r] or (band_hz and not band_hz[0] <= f <= band_hz[1]):
            continue
        twins = [k for k in range(len(modes)) if abs(modes.frequency_hz[k] / f - 1) < 1e-3]
        basis = np.linalg.qr(shapes[:, twins])[0]

        def agreement(shape):
            shape = shape / scale
            return float(np.linalg.norm(basis.conj().T @ shape) ** 2 / np.vdot(shape, shape).real)

        options = [(agreement(m.shape), m) for m in identified
                   if abs(m.frequency_hz / f - 1) <= frequency_tolerance]
        options = [(value, m) for value, m in options if value >= mac_threshold]
        if options:
            value, best = max(options, key=lambda x: (x[0], -abs(x[1].frequency_hz / f - 1)))
            pairs.append(Pair(f, float(modes.damping_ratio[r]), modes.dominant[r], best.frequency_hz,
                              best.damping_ratio, value))
        else:
            pairs.append(Pair(f, float(modes.damping_ratio[r]), modes.dominant[r], None, None, 0.0))
    return pairs

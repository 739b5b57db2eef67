"""Stability margins of a feedback loop broken at one sensor.

The loop convention is the model's (:class:`idworkbench.model.elements.Loop`): the drive is
``gain * filter`` of the sensor signal, so the negative-feedback loop gain is
L(s) = -G(s) K(s), with G from the drives to the sensor and K from the sensor to the
drives. One sensor fed to several drives (a hierarchy) is one loop.
"""

from __future__ import annotations

from dataclasses import dataclass

import control
import numpy as np

from ..model.elements import Loop
from .freqresp import frequency_response
from .signals import laws_matrices


@dataclass(frozen=True)
class Margins:
    unity_gain_hz: float        # where |L| crosses 1 (the last crossing)
    phase_margin_deg: float
    gain_margin_db: float       # gain increase to instability: inf when no -180 deg crossing has |L| < 1
    stable: bool                # the closed loop
    gain_reduction_margin_db: float = np.inf
    """Gain decrease to instability, for a conditionally stable loop (its phase passes
    -180 deg where |L| > 1, as hierarchical and boosted loops do): inf when it does not."""

    def __str__(self) -> str:
        lower = ("" if not np.isfinite(self.gain_reduction_margin_db) else
                 f", conditionally stable: {self.gain_reduction_margin_db:.1f} dB of gain reduction")
        return (f"unity gain at {self.unity_gain_hz:.4g} Hz, phase margin {self.phase_margin_deg:.1f} deg, "
                f"gain margin {self.gain_margin_db:.1f} dB{lower}, "
                f"closed loop {'stable' if self.stable else 'UNSTABLE'}")

    def to_dict(self) -> dict:
        def finite(x):
            return float(x) if np.isfinite(x) else None
        return {"unity_gain_hz": finite(self.unity_gain_hz), "phase_margin_deg": finite(self.phase_margin_deg),
                "gain_margin_db": finite(self.gain_margin_db),
                "gain_reduction_margin_db": finite(self.gain_reduction_margin_db), "stable": self.stable}


def loop_margins(plant: control.StateSpace, controller: control.StateSpace,
                 band_hz: tuple[float, float] = (1e-3, 1e4)) -> Margins:
    """Margins of the negative-feedback loop L = -G K (the model's sign convention),
    broken at the one sensor: ``plant`` G from the drives to that sensor (1 x m),
    ``controller`` K from it to the drives (m x 1), so one signal fed to several stages
    (a hierarchy) is one loop. From the loop's frequency response on a dense grid
    (high-order transfer-function polynomials are not accurate enough for a
    suspension) and the closed loop's poles."""
    f = np.logspace(np.log10(band_hz[0]), np.log10(band_hz[1]), 20000)
    # plant and controller apart: the controller's repeated filter poles have no
    # eigenvector basis, and would send the whole loop to direct solves
    g = frequency_response(plant.A, plant.B, plant.C, plant.D, f)
    k = frequency_response(controller.A, controller.B, controller.C, controller.D, f, method="direct")
    h = -np.einsum("fij,fjk->fik", g, k)[:, 0, 0]
    mag, phase = np.abs(h), np.unwrap(np.angle(h))
    down = np.flatnonzero((mag[:-1] >= 1) & (mag[1:] < 1))
    if len(down):
        i = down[-1]
        ugf, pm = f[i], np.degrees(phase[i]) + 180.0
        pm = (pm + 180.0) % 360.0 - 180.0
    else:
        ugf, pm = np.nan, np.inf
    wrapped = np.degrees(phase) % 360.0 - 180.0       # 0 where the phase is -180 (mod 360)
    cross = [i for i in np.flatnonzero(np.sign(wrapped[:-1]) != np.sign(wrapped[1:])) if abs(wrapped[i]) < 90]
    below = [mag[i] for i in cross if mag[i] < 1]
    above = [mag[i] for i in cross if mag[i] >= 1]
    gm = float(-20 * np.log10(max(below))) if below else np.inf
    reduction = float(20 * np.log10(min(above))) if above else np.inf
    closed = control.feedback(plant, -controller, sign=-1)     # u = K y added to the drive
    stable = bool(np.all(np.linalg.eigvals(closed.A).real < 0)) if closed.nstates else True
    return Margins(float(ugf), float(pm), gm, stable, reduction)


def drives_to_sensor(plant: control.StateSpace, drives: list[str], sensor: str) -> control.StateSpace:
    """The part of ``plant`` from ``drives`` to one ``sensor`` (1 x m)."""
    inputs, outputs = list(plant.input_labels), list(plant.output_labels)
    cols, row = [inputs.index(d) for d in drives], outputs.index(sensor)
    return control.ss(plant.A, plant.B[:, cols], plant.C[[row]], plant.D[[row]][:, cols])


def laws_as_controller(laws: list[Loop]) -> control.StateSpace:
    """Laws that read one sensor as one controller from it to their drives (m x 1, a
    row per law, as :func:`drives_to_sensor` takes them)."""
    return control.ss(*laws_matrices(dict(enumerate(laws)), [laws[0].input], [law.output for law in laws]))

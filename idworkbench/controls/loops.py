"""Classical loop design for the seed's local loops: velocity damping and complementary
blends, with the gain and phase margins of the resulting loop.

The loop convention is the model's (:class:`idworkbench.model.elements.Loop`): the drive is
``gain * filter`` of the sensor signal, so the negative-feedback loop gain is
L(s) = -gain * filter(s) * G(s) with G the plant from drive to sensor.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable

import control
import numpy as np

from ..errors import WorkbenchError
from ..model.elements import Loop
from ..model.filters import Filter, complementary_pair
from ..system.signals import System


@dataclass(frozen=True)
class Margins:
    unity_gain_hz: float        # where |L| crosses 1 (the last crossing)
    phase_margin_deg: float
    gain_margin_db: float       # inf when the phase never crosses -180 deg
    stable: bool                # the closed loop

    def __str__(self) -> str:
        return (f"unity gain at {self.unity_gain_hz:.4g} Hz, phase margin {self.phase_margin_deg:.1f} deg, "
                f"gain margin {self.gain_margin_db:.1f} dB, closed loop {'stable' if self.stable else 'UNSTABLE'}")


@dataclass(frozen=True)
class LoopDesign:
    loop: Loop
    margins: Margins

    def __str__(self) -> str:
        return f"{self.loop.input} -> {self.loop.output}: gain {self.loop.gain:.4g}; {self.margins}"


def _siso(sys: control.StateSpace, inp: str, out: str) -> control.StateSpace:
    i, o = list(sys.input_labels).index(inp), list(sys.output_labels).index(out)
    return control.ss(sys.A, sys.B[:, [i]], sys.C[[o]], sys.D[[o]][:, [i]])


def loop_margins(plant: control.StateSpace, controller: control.StateSpace,
                 band_hz: tuple[float, float] = (1e-3, 1e4)) -> Margins:
    """Margins of the negative-feedback loop L = -K G (the model's sign convention), from
    the loop's frequency response on a dense grid (high-order transfer-function
    polynomials are not accurate enough for a suspension) and the closed loop's poles."""
    from ..system.freqresp import frequency_response
    loop = -controller * plant
    f = np.logspace(np.log10(band_hz[0]), np.log10(band_hz[1]), 20000)
    h = frequency_response(loop.A, loop.B, loop.C, loop.D, f)[:, 0, 0]
    mag, phase = np.abs(h), np.unwrap(np.angle(h))
    down = np.flatnonzero((mag[:-1] >= 1) & (mag[1:] < 1))
    if len(down):
        i = down[-1]
        ugf, pm = f[i], np.degrees(phase[i]) + 180.0
        pm = (pm + 180.0) % 360.0 - 180.0
    else:
        ugf, pm = np.nan, np.inf
    wrapped = (np.degrees(phase) + 180.0) % 360.0 - 180.0       # 0 where the phase is -180
    cross = np.flatnonzero(np.sign(wrapped[:-1]) != np.sign(wrapped[1:]))
    cross = [i for i in cross if abs(wrapped[i]) < 90 and mag[i] < 1]
    gm = float(-20 * np.log10(max(mag[i] for i in cross))) if cross else np.inf
    closed = control.feedback(plant, -controller, sign=-1)     # u = K y added to the drive
    stable = bool(np.all(np.linalg.eigvals(closed.A).real < 0)) if closed.nstates else True
    return Margins(float(ugf), float(pm), gm, stable)


def velocity_damping(system: System, sensor: str, drive: str, unity_gain_hz: float, *,
                     roll_off_hz: float | None = None, open: Iterable[str] = ()) -> LoopDesign:
    """A velocity-damping law for a displacement sensor: gain * s / (2 pi), rolled off
    by two poles at ``roll_off_hz`` (default 10 x the unity-gain frequency), with the
    gain set so |L| = 1 at ``unity_gain_hz`` and the sign that damps (the stable
    closed loop with the larger phase margin). ``open``: other laws left open."""
    plant = _siso(system.closed_loop(open=open), drive, sensor)
    f_r = roll_off_hz or 10 * unity_gain_hz
    shape = Filter(1.0, zeros_hz=(0.0,), poles_hz=(f_r, f_r))
    g_at = abs(shape.response([unity_gain_hz])[0] *
               (plant.C @ np.linalg.solve(2j * np.pi * unity_gain_hz * np.eye(plant.nstates) - plant.A,
                                          plant.B) + plant.D)[0, 0])
    best = None
    for sign in (-1.0, 1.0):
        gain = sign / g_at
        m = loop_margins(plant, gain * shape.statespace())
        if m.stable and (best is None or m.phase_margin_deg > best.margins.phase_margin_deg):
            best = LoopDesign(Loop(sensor, drive, gain, shape), m)
    if best is None:
        raise WorkbenchError(f"no damping gain for {sensor} -> {drive} at {unity_gain_hz} Hz gives a "
                         "stable loop (try another unity-gain frequency or roll-off)")
    return best


@dataclass(frozen=True)
class BlendCheck:
    crossover_hz: float
    order: int
    complementarity_error: float    # max |L + H - 1| over 1e-3 .. 1e3 x crossover
    low_at_10x: float               # |L| a decade above the crossover
    high_at_tenth: float            # |H| a decade below


def complementary_blend(crossover_hz: float, order: int = 2) -> tuple[control.StateSpace, control.StateSpace, BlendCheck]:
    """The complementary pair of :func:`idworkbench.model.filters.complementary_pair`, checked."""
    low, high = complementary_pair(crossover_hz, order)
    f = crossover_hz * np.logspace(-3, 3, 601)
    lr, hr = low(2j * np.pi * f), high(2j * np.pi * f)
    resp = lambda sys, x: abs(sys(2j * np.pi * x))
    return low, high, BlendCheck(crossover_hz, order, float(np.abs(lr + hr - 1).max()),
                                 float(resp(low, 10 * crossover_hz)), float(resp(high, crossover_hz / 10)))

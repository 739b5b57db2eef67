"""Classical loop design: the seed's local loops (velocity damping, complementary
blends) and a hierarchy of global loops from one sensor, each with the margins of the
resulting loop (:mod:`idworkbench.system.margins`).

The loop convention is the model's (:class:`idworkbench.model.elements.Loop`): the drive is
``gain * filter`` of the sensor signal, so the negative-feedback loop gain is
L(s) = -gain * filter(s) * G(s) with G the plant from drive to sensor.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import control
import numpy as np

from ..errors import WorkbenchError
from ..model.elements import Loop
from ..model.filters import Filter, complementary_pair
from ..system.margins import Margins, drives_to_sensor, laws_as_controller, loop_margins
from ..system.signals import System


@dataclass(frozen=True)
class LoopDesign:
    loop: Loop
    margins: Margins

    def __str__(self) -> str:
        return f"{self.loop.input} -> {self.loop.output}: gain {self.loop.gain:.4g}; {self.margins}"


def _siso(sys: control.StateSpace, inp: str, out: str) -> control.StateSpace:
    i, o = list(sys.input_labels).index(inp), list(sys.output_labels).index(out)
    return control.ss(sys.A, sys.B[:, [i]], sys.C[[o]], sys.D[[o]][:, [i]])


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
class HierarchyDesign:
    """One sensor fed back to several stages of a pendulum, each in its own band."""

    loops: dict[str, Loop]          # name -> law, the lowest stage (fastest) first
    crossovers_hz: tuple[float, ...]
    margins: Margins

    def __str__(self) -> str:
        bands = ", ".join(f"{a} / {b} at {f:.3g} Hz" for (a, b), f in
                          zip(zip([l.output for l in self.loops.values()],
                                  [l.output for l in list(self.loops.values())[1:]]), self.crossovers_hz))
        return f"hierarchy from {next(iter(self.loops.values())).input}: crossovers {bands}; {self.margins}"


def hierarchical_loops(system: System, sensor: str, drives: Sequence[str], unity_gain_hz: float,
                       crossovers_hz: Sequence[float], *, names: Sequence[str] | None = None,
                       open: Iterable[str] = ()) -> HierarchyDesign:
    """Global control of a pendulum's lowest stage from one displacement ``sensor``
    (a test-mass length readout), shared between ``drives`` (lowest stage first: test
    mass, PUM, UIM) so that each upper stage takes the signal below its crossover with
    the stage under it: the range goes where the force is cheap, the noise where it is
    filtered by the pendulum.

    The common servo is a lead at ``unity_gain_hz`` (zero at f_u / 3, pole at 3 f_u), a
    boost below crossovers[0] / 4 with a leaky integrator (pole at 1 mHz, so the paths'
    integrators do not leave a mode at zero), and a low-pass at 12 f_u. The first
    crossover lies above the pendulum's last resonance, where the upper stage's path
    falls as 1/f^2 relative to the lowest one and is 180 deg from it: that path gets a
    zero at crossovers[0] / 4 and a double pole at 20 crossovers[0], so that at the
    crossover the two add instead of cancelling (measured on bsc_reference: 15 deg
    apart at 2 Hz; 106 deg apart at its second crossover, 0.3 Hz).
    Further crossovers lie below the resonances, where the paths are in phase: each
    path there is the one below it low-passed at crossover / 60 and rolled off by a
    double pole at 6.7 x crossover. The gains are set from the plant so that the paths'
    loop gains are equal at each crossover and the total is one at ``unity_gain_hz``;
    the overall sign is the one that gives a stable closed loop.

    ``names``: the laws' names (default ``global_<drive>``); ``open``: other laws left
    open (the ones being designed, when the model already holds them)."""
    from ..system.freqresp import frequency_response
    if len(crossovers_hz) != len(drives) - 1:
        raise WorkbenchError(f"{len(drives)} drives need {len(drives) - 1} crossovers, not {len(crossovers_hz)}")
    g = drives_to_sensor(system.closed_loop(open=open), list(drives), sensor)

    def path_response(k: int, shape: Filter, f: float) -> complex:
        gk = control.ss(g.A, g.B[:, [k]], g.C, g.D[:, [k]])
        return complex(frequency_response(gk.A, gk.B, gk.C, gk.D, [f])[0, 0, 0] * shape.response([f])[0])

    fu = unity_gain_hz
    shapes = [Filter(1.0, zeros_hz=(fu / 3, crossovers_hz[0] / 4), poles_hz=(1e-3, 3 * fu, 12 * fu))]
    for k, fc in enumerate(crossovers_hz, start=1):
        prev = shapes[-1]
        if k == 1:
            extra_z, extra_p = (fc / 4,), (20 * fc, 20 * fc)
        else:
            extra_z, extra_p = (), (fc / 60, 6.7 * fc, 6.7 * fc)
        shape = Filter(1.0, prev.zeros_hz + extra_z, prev.poles_hz + extra_p)
        # prev carries its gain, shape has gain 1: the ratio is this path's gain
        shapes.append(Filter(abs(path_response(k - 1, prev, fc) / path_response(k, shape, fc)),
                             shape.zeros_hz, shape.poles_hz))
    total = sum(path_response(k, sh, fu) for k, sh in enumerate(shapes))
    gain = 1.0 / abs(total)
    names = list(names) if names is not None else [f"global_{d}" for d in drives]
    best = None
    for sign in (-1.0, 1.0):
        loops = {n: Loop(sensor, d, sign * gain, sh) for n, d, sh in zip(names, drives, shapes)}
        controller = laws_as_controller(list(loops.values()))
        closed = control.feedback(g, -controller, sign=-1)
        if np.linalg.eigvals(closed.A).real.max() >= 0:     # the margins of a loop that fails say nothing
            continue
        m = loop_margins(g, controller, (1e-3, 1e3))
        if best is None or m.phase_margin_deg > best.margins.phase_margin_deg:
            best = HierarchyDesign(loops, tuple(crossovers_hz), m)
    if best is None:
        raise WorkbenchError(f"no sign of the hierarchy {sensor} -> {', '.join(drives)} gives a stable loop "
                             f"at {fu} Hz (try other crossovers or a lower unity-gain frequency)")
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

"""Where a candidate effect puts the model's modes: a smooth screen and a start for its refit.

Along a parameter that moves lightly damped resonances the transfer functions' chi2
is spiky: a resonance moved part of the way misfits more than one left where it was.
On the quad (6 top drives to 12 stage motions, 300 lines 0.1-20 Hz, 1 % noise) with
the test mass 2 % heavy, chi2 per point is 1.6e4 at the model, 3.1e3 at +1 %, 38 at
+1.75 %, 0.98 at +2 % and 1.9e3 at +2.25 %; the first-order step from the model is
+0.06 %. The modal frequencies move smoothly. So the measured modes are identified
once, at the order the data choose, and only the physical ones kept
(:func:`sysid.modal.identify_modes`), then paired with the model's by frequency and
MAC with the outputs on one scale (:func:`idworkbench.fitting.pairing.pair_modes`), and each
candidate's parameters are fitted to the paired frequencies (ln f),
with the candidate's prior as a Tikhonov term. On that quad 22 of its 24 modes in the
band pair (the PUM bounce and roll, undamped, leave no trace in 300 lines), within
1.7e-4 of the truth, in 0.6 s; measured at all 24 stage motions the same 22 within
2.4e-4 in 1.6 s. Each at the frequency its cluster of the stabilization diagram
settled at: the chosen order's own pole of the test mass's x mode was 5.8e-3 off.

:func:`idworkbench.fitting.diagnose.diagnose` uses it when its best refit misses the
noise (the modal fit screens every candidate, and starts each refit where it fits the
transfer functions better); :func:`idworkbench.fitting.diagnose.fit_effects` offers it
to every block fit. The fit is Levenberg-Marquardt to convergence, each measured mode
followed among the model's by its shape (modes cross as parameters move). On the quad
built to another design (seven parameters off, its lowest modes 1-7 % away, chi2 per
point 4.1e4) the block of 23 masses, stiffnesses, lengths and break-offs, fitted to 19
paired frequencies, starts the transfer functions' refit at chi2 16-43, and the refit
reaches the noise; three Gauss-Newton steps left it at 1.5e3, the first-order start
at 1444 after ten minutes. The shapes' differences as residuals too made it worse
(131): the lowest modes' shapes turn fast with the parameters. With fewer pairs than
parameters the prior holds what the frequencies cannot decide, and the refit on the
transfer functions decides it.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from sysid.errors import IdentificationError
from sysid.modal import identify_modes
from sysid.scaling import channel_scaling

from ..data.measurement import TransferData
from ..errors import ModelError, WorkbenchError
from ..model.model import Model
from ..physics.equilibrium import EquilibriumError
from ..system.signals import build
from .effects import Effect
from .pairing import pair_modes, sensor_shapes

FREQUENCY_SIGMA = 1e-3   # relative uncertainty of an identified frequency (measured: 1e-5 to 1e-3)
FOLLOW = 0.15            # a target is followed among the model's modes within this relative frequency
ITERATIONS = 30          # Levenberg-Marquardt Jacobians on the paired frequencies at most (the
                         # quad 7 parameters off, in a block of 23: 3 Gauss-Newton steps left
                         # chi2 per point at 1.5e3, 30 at 16)
CONVERGED = 1e-4         # ... ending when the misfit falls by less than this fraction
STEP = 1e-2              # finite-difference step, in prior widths
DAMPING_TRIES = 6        # Levenberg-Marquardt: each ten times the last damping
PENALTY = 1e4            # misfit of each pair for a model that is not physical
DIAGRAM_MARGIN = 24      # the stabilization diagram's top: two states per model mode in the band and
                         # this many more (noise, filters, and the orders above the system's at
                         # which its modes show they recur; the quad's 24 modes: order 68 chosen of 72)
RESONANCE_DAMPING = 0.05 # an unpartnered measured mode more damped than this is not a resonance
                         # of the hardware (identification's noise poles are)


@dataclass(frozen=True)
class ModalTargets:
    """The measured modes paired with the model's: the model's frequencies (Hz) at the
    pairing, the measured frequencies and the measured shapes at ``outputs``; and the
    measured modes that have no partner in the model (where an unmodelled resonance
    may be). Shapes are compared output by output divided by ``output_scale`` (the
    data's channel scales, in the outputs' units)."""

    model_hz: tuple[float, ...]
    measured_hz: tuple[float, ...]
    measured_shapes: tuple[np.ndarray, ...]
    outputs: tuple[str, ...]
    closed: bool = False
    unpartnered_hz: tuple[float, ...] = ()     # measured modes in the band no model mode pairs with
    output_scale: tuple[float, ...] | None = None

    def misfit(self, model: Model, effect: Effect | None = None, theta=()) -> np.ndarray:
        """(ln f_model - ln f_measured) / FREQUENCY_SIGMA of each measured mode, against
        the model's mode (with ``effect`` at ``theta``) whose shape at the outputs agrees
        best among those within FOLLOW of its frequency (modes cross as parameters
        move); PENALTY where that model is not physical."""
        try:
            system = build(model if effect is None else effect.apply(model, theta))
            modes = system.modes(closed=True) if self.closed else system.mechanics.modes()
        except (ModelError, EquilibriumError):
            return np.full(len(self.measured_hz), PENALTY)
        scale = np.ones(len(self.outputs)) if self.output_scale is None else np.array(self.output_scale)
        shapes = sensor_shapes(system, modes, self.outputs) / scale[:, None]
        shapes = shapes / np.maximum(np.linalg.norm(shapes, axis=0), 1e-300)
        found = modes.frequency_hz
        followed = []
        for f, shape in zip(self.measured_hz, self.measured_shapes):
            shape = shape / scale
            near = np.flatnonzero(np.abs(found / f - 1) <= FOLLOW)
            if len(near) == 0:
                near = np.array([np.argmin(np.abs(found - f))])
            followed.append(found[near[np.argmax(np.abs(shapes[:, near].conj().T @ shape))]])
        return np.log(np.array(followed) / np.array(self.measured_hz)) / FREQUENCY_SIGMA


def modal_targets(model: Model, data: TransferData, closed: bool = False) -> ModalTargets | None:
    """Identify the measured modes and pair them with ``model``'s; None when the data
    give no pair (too few frequencies, outputs the pairing cannot map)."""
    system = build(model)
    modes = system.modes(closed=True) if closed else system.mechanics.modes()
    band = (float(data.frequency_hz.min()), float(data.frequency_hz.max()))
    in_band = int(np.sum((modes.frequency_hz >= band[0]) & (modes.frequency_hz <= band[1])))
    usable = data.usable
    response = np.where(usable, data.response, 0.0)
    # unusable points are weighted out, not dropped: a dead channel is unusable at every frequency
    uncertainty = np.where(usable, data.uncertainty, 1e6)
    try:
        identified = identify_modes(data.frequency_hz, response, uncertainty, max_order=2 * in_band + DIAGRAM_MARGIN)
        # each physical mode at the frequency its cluster settled at across orders
        measured = [replace(m, frequency_hz=float(f))
                    for m, f, ok in zip(identified.modes, identified.settled_hz(), identified.physical) if ok]
        scale = channel_scaling(response).output
        pairs = pair_modes(system, measured, data.outputs, band_hz=band, closed=closed, output_scale=scale)
    except (IdentificationError, WorkbenchError, np.linalg.LinAlgError):
        return None
    pairs = [p for p in pairs if p.identified_hz is not None]
    if not pairs:
        return None
    shape = {m.frequency_hz: m.shape for m in measured}
    partnered = {p.identified_hz for p in pairs}
    unpartnered = tuple(m.frequency_hz for m in measured if m.frequency_hz not in partnered
                        and band[0] <= m.frequency_hz <= band[1] and 0 < m.damping_ratio < RESONANCE_DAMPING)
    return ModalTargets(tuple(p.model_hz for p in pairs), tuple(p.identified_hz for p in pairs),
                        tuple(shape[p.identified_hz] for p in pairs), tuple(data.outputs), closed, unpartnered,
                        tuple(map(float, scale)))


def modal_fit(targets: ModalTargets, model: Model, effect: Effect, prior: np.ndarray,
              lower: np.ndarray, iterations: int = ITERATIONS) -> tuple[np.ndarray, float]:
    """The effect's parameters fitted to the paired modes, with (theta / prior)^2 as a
    Tikhonov term, and that fit's cost (the sum of both squares): Levenberg-Marquardt
    in prior widths, ``iterations`` Jacobians (len(prior) + 1 models each). One
    iteration is the screening."""
    theta = np.zeros(len(prior))

    def residual(t: np.ndarray) -> np.ndarray:
        return np.concatenate([targets.misfit(model, effect, t), t / prior])

    current = residual(theta)
    damping = 1e-3
    for _ in range(iterations):
        jac = np.array([(residual(theta + STEP * prior * e) - current) / STEP
                        for e in np.eye(len(theta))]).T          # per prior width
        normal, gradient = jac.T @ jac, jac.T @ current
        for _ in range(DAMPING_TRIES):
            step = np.linalg.solve(normal + damping * np.diag(np.diag(normal) + 1e-12), -gradient)
            trial = np.maximum(theta + step * prior, lower + 1e-3 * prior)
            value = residual(trial)
            if value @ value < current @ current:
                damping = max(damping / 10, 1e-6)
                break
            damping *= 10
        else:
            break
        converged = value @ value > (1 - CONVERGED) * (current @ current)
        theta, current = trial, value
        if converged:
            break
    return theta, float(current @ current)

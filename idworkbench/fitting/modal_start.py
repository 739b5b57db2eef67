"""Where a candidate effect puts the model's modes: a smooth screen and a start for its refit.

Along a parameter that moves lightly damped resonances the transfer functions' chi2
is spiky: a resonance moved part of the way misfits more than one left where it was.
On the quad (6 top drives to 12 stage motions, 300 lines 0.1-20 Hz, 1 % noise) with
the test mass 2 % heavy, chi2 per point is 1.6e4 at the model, 3.1e3 at +1 %, 38 at
+1.75 %, 0.98 at +2 % and 1.9e3 at +2.25 %; the first-order step from the model is
+0.06 %. The modal frequencies move smoothly. So the measured modes are identified
once (frequency-domain subspace, :func:`sysid.subspace.identify`) and paired with the
model's by frequency and MAC (:func:`idworkbench.fitting.pairing.pair_modes`), and each
candidate's parameters are fitted to the paired frequencies: Gauss-Newton on ln f,
with the candidate's prior as a Tikhonov term. On that quad the identified
frequencies are within 1e-3 of the truth's (most within 1e-4) in 0.25 s.

:func:`idworkbench.fitting.diagnose.diagnose` uses it when its best refit misses the
noise (the modal fit screens every candidate, and starts each refit where it fits the
transfer functions better); :func:`idworkbench.fitting.diagnose.fit_effects` offers it
to every block fit. A dozen parameters against a dozen paired modes is a start, not an
answer: the far-away triple's block reached the noise from it on one noise draw of
three, and 58x lower chi2 on the others.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sysid.errors import IdentificationError
from sysid.subspace import identify, modal_parameters

from ..errors import ModelError, WorkbenchError
from ..data.measurement import TransferData
from ..model.model import Model
from ..physics.equilibrium import EquilibriumError
from ..system.signals import build
from .effects import Effect
from .pairing import pair_modes

FREQUENCY_SIGMA = 1e-3   # relative uncertainty of an identified frequency (measured: 1e-5 to 1e-3)
EXTRA_ORDER = 12         # states identified beyond two per model mode in the band (noise, filters)
ITERATIONS = 3           # Gauss-Newton steps on the paired frequencies (the first that does
                         # not lower the misfit ends them: on the far-away triple, halving it
                         # and going on to 6 fitted the frequencies better, the data worse)
STEP = 1e-2              # finite-difference step, in prior widths
PENALTY = 1e4            # misfit of each pair for a model that is not physical


@dataclass(frozen=True)
class ModalTargets:
    """The model's modes (Hz) paired with a measured one, and the measured frequencies."""

    model_hz: tuple[float, ...]
    measured_hz: tuple[float, ...]
    closed: bool = False

    def misfit(self, model: Model, effect: Effect | None = None, theta=()) -> np.ndarray:
        """(ln f_model - ln f_measured) / FREQUENCY_SIGMA of each pair, each paired mode
        followed to the nearest frequency of the model (with ``effect`` at ``theta``);
        PENALTY where that model is not physical."""
        try:
            system = build(model if effect is None else effect.apply(model, theta))
            modes = system.modes(closed=True) if self.closed else system.mechanics.modes()
        except (ModelError, EquilibriumError):
            return np.full(len(self.model_hz), PENALTY)
        found = modes.frequency_hz
        followed = np.array([found[np.argmin(np.abs(found - f))] for f in self.model_hz])
        return np.log(followed / np.array(self.measured_hz)) / FREQUENCY_SIGMA


def modal_targets(model: Model, data: TransferData, closed: bool = False) -> ModalTargets | None:
    """Identify the measured modes and pair them with ``model``'s; None when the data
    give no pair (too few frequencies for the order, outputs the pairing cannot map)."""
    system = build(model)
    modes = system.modes(closed=True) if closed else system.mechanics.modes()
    band = (float(data.frequency_hz.min()), float(data.frequency_hz.max()))
    in_band = int(np.sum((modes.frequency_hz >= band[0]) & (modes.frequency_hz <= band[1])))
    usable = data.usable
    response = np.where(usable, data.response, 0.0)
    # unusable points are weighted out, not dropped: a dead channel is unusable at every frequency
    uncertainty = np.where(usable, data.uncertainty, 1e6)
    try:
        identified = identify(data.frequency_hz, response, 2 * in_band + EXTRA_ORDER, uncertainty=uncertainty)
        pairs = pair_modes(system, modal_parameters(identified), data.outputs, band_hz=band, closed=closed)
    except (IdentificationError, WorkbenchError, np.linalg.LinAlgError):
        return None
    pairs = [p for p in pairs if p.identified_hz is not None]
    if not pairs:
        return None
    return ModalTargets(tuple(p.model_hz for p in pairs), tuple(p.identified_hz for p in pairs), closed)


def modal_fit(targets: ModalTargets, model: Model, effect: Effect, prior: np.ndarray,
              lower: np.ndarray, iterations: int = ITERATIONS) -> tuple[np.ndarray, float]:
    """The effect's parameters fitted to the paired frequencies, with (theta / prior)^2
    as a Tikhonov term, and that fit's cost (the sum of both squares). One iteration
    (len(prior) + 2 models) is the screening; the frequencies move nearly linearly."""
    theta = np.zeros(len(prior))

    def residual(t: np.ndarray) -> np.ndarray:
        return np.concatenate([targets.misfit(model, effect, t), t / prior])

    current = residual(theta)
    for _ in range(iterations):
        jac = np.array([(residual(theta + STEP * prior * e) - current) / (STEP * prior[k])
                        for k, e in enumerate(np.eye(len(theta)))]).T
        step, *_ = np.linalg.lstsq(jac, -current, rcond=1e-10)
        trial = np.maximum(theta + step, lower + 1e-3 * prior)
        value = residual(trial)
        if value @ value >= current @ current:
            break
        theta, current = trial, value
    return theta, float(current @ current)

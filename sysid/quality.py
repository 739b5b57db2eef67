"""How well a model fits its data, channel by channel.

One global number hides a suspension's small channels: a lower stage's response, a
cross-coupling, decades below the largest. So each channel (output, input) gets

- ``error``: max over frequency of |model - data|, over max |data| of that channel
  (what a plot of the channel shows);
- ``noise``: the same for the data's own noise, max |data| sigma over max |data| (a
  model at the noise has an error of a few times this: the largest of many draws);
- ``chi2``: the weighted misfit per point, each point's noise taken as identification
  takes it (:mod:`sysid.scaling`: relative uncertainties down to the dynamic range);
  about 1 for a model at the noise.

Negligible channels (:func:`sysid.scaling.negligible_channels`) and channels without
a finite point are not judged: their entries are NaN.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .scaling import channel_scaling

POOR_CHI2 = 10.0     # a channel whose chi2 per point is above this misses its noise by far


@dataclass(frozen=True)
class ChannelErrors:
    """Per-channel fit of a model (p x m arrays, NaN where a channel is not judged)."""

    error: np.ndarray
    noise: np.ndarray
    chi2: np.ndarray
    judged: np.ndarray

    @property
    def median_error(self) -> float:
        return float(np.median(self.error[self.judged])) if self.judged.any() else float("nan")

    @property
    def median_noise(self) -> float:
        return float(np.median(self.noise[self.judged])) if self.judged.any() else float("nan")

    @property
    def median_chi2(self) -> float:
        return float(np.median(self.chi2[self.judged])) if self.judged.any() else float("nan")

    @property
    def mean_chi2(self) -> float:
        """The chi2 per point over every judged channel (a median hides a few channels
        far from their noise)."""
        return float(np.mean(self.chi2[self.judged])) if self.judged.any() else float("nan")

    def poor(self) -> list[tuple[int, int]]:
        """(output, input) of the judged channels whose chi2 exceeds :data:`POOR_CHI2`."""
        return [tuple(map(int, k)) for k in np.argwhere(self.judged & (self.chi2 > POOR_CHI2))]

    def summary(self, outputs=None, inputs=None) -> str:
        """One line: the medians, and which channels miss their noise by far."""
        judged = int(self.judged.sum())
        if not judged:
            return "no channel to judge"
        line = (f"per-channel error median {self.median_error:.3g} (noise {self.median_noise:.3g}), "
                f"chi2 per point median {self.median_chi2:.3g}, mean {self.mean_chi2:.3g}, over {judged} channels")
        poor = self.poor()
        if poor:
            name = lambda o, i: (f"{outputs[o]}/{inputs[i]}" if outputs is not None and inputs is not None
                                 else f"({o}, {i})")
            worst = sorted(poor, key=lambda k: -self.chi2[k])[:3]
            line += (f"; the fit misses the noise by far (chi2 > {POOR_CHI2:g}) on {len(poor)} of them, worst "
                     + ", ".join(f"{name(*k)} {self.chi2[k]:.3g}" for k in worst))
        return line

    def to_dict(self, outputs=None, inputs=None) -> dict:
        finite = lambda a: [[float(x) if np.isfinite(x) else None for x in row] for row in a]
        out = {"median_error": self.median_error, "median_noise": self.median_noise,
               "median_chi2": self.median_chi2, "mean_chi2": self.mean_chi2, "poor_chi2": POOR_CHI2,
               "poor": [list(k) for k in self.poor()],
               "error": finite(self.error), "noise": finite(self.noise), "chi2": finite(self.chi2),
               "judged": self.judged.tolist()}
        if outputs is not None:
            out["outputs"], out["inputs"] = list(outputs), list(inputs)
        return out


def channel_errors(model_response: np.ndarray, response: np.ndarray,
                   uncertainty: np.ndarray | None = None) -> ChannelErrors:
    """The per-channel fit of ``model_response`` to ``response`` (both [f, o, i]) with
    relative standard ``uncertainty`` (None: no noise known, chi2 and noise NaN)."""
    h = np.asarray(response, complex)
    model = np.asarray(model_response, complex)
    scaling = channel_scaling(h)
    finite = np.isfinite(h) & np.isfinite(model)
    if uncertainty is not None:
        finite &= np.isfinite(uncertainty)
    judged = ~scaling.negligible & finite.any(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        peak = np.where(finite, np.abs(h), 0.0).max(axis=0)
        error = np.where(finite, np.abs(model - h), 0.0).max(axis=0) / peak
        if uncertainty is None:
            noise = chi2 = np.full(peak.shape, np.nan)
        else:
            sigma = np.where(finite, uncertainty, 0.0)
            noise = (np.abs(h) * sigma).max(axis=0) / peak
            scaled_noise = scaling.noise(scaling.scale(np.where(finite, h, 0.0)), sigma)
            misfit = np.where(finite, np.abs(scaling.scale(np.where(finite, model - h, 0.0))) / scaled_noise, 0.0)
            chi2 = np.sum(misfit ** 2, axis=0) / np.maximum(finite.sum(axis=0), 1)
    nan = np.where(judged, 1.0, np.nan)
    return ChannelErrors(error * nan, noise * nan, chi2 * nan, judged)

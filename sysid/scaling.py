"""Channel scaling: identification that does not depend on units.

A suspension measured in physical units has channels many decades apart (a top-mass
drive to its own pitch in rad/(N m), to the test mass's length in m/N), and the
subspace projection's SVD and the least squares of B and D see only the largest.
Every output row and input column of H is therefore divided by a scale before
identification, and the model is scaled back after:

    H[o, i] = s_o Hs[o, i] t_i,      C = S Cs,  B = Bs T,  D = S Ds T.

The scales are the rank-one fit log max_f |H[o, i]| ~ log s_o + log t_i over the
channels that carry a signal, in least squares. A rescaling of any outputs or inputs
shifts the logarithms and the fit alike, so the scaled data, hence the poles and
the scaled residues, are the same to rounding in any units.

A channel more than :data:`DYNAMIC_RANGE` below its scale s_o t_i (the decoupled
cross terms of a symmetric suspension, 1e-15 of their neighbours: rounding, not
signal) is *negligible*: its data is read as zero within that range, like a channel
of zeros, and it is not judged. Without that, weights 1 / (|H| sigma) from relative
uncertainties put rounding noise 1e15 times above the signal, and the least squares
made B zero. For the same reason no point's noise is taken below ``sigma``
:data:`DYNAMIC_RANGE` in scaled units: a relative uncertainty holds down to the
measurement's dynamic range, and below it the noise is absolute.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

DYNAMIC_RANGE = 1e-6     # a channel (or point) further below its scale is read as zero within it


@dataclass(frozen=True)
class ChannelScaling:
    """Per-output scales ``output`` (p), per-input scales ``input`` (m), in the data's
    units, and the ``negligible`` channels (p x m)."""

    output: np.ndarray
    input: np.ndarray
    negligible: np.ndarray

    def scale(self, response: np.ndarray) -> np.ndarray:
        """``response[f, o, i]`` in scaled units, negligible channels zero."""
        scaled = np.asarray(response, complex) / (self.output[:, None] * self.input[None, :])
        return np.where(self.negligible[None], 0.0, scaled)

    def noise(self, scaled: np.ndarray, uncertainty: np.ndarray | None) -> np.ndarray | None:
        """Absolute standard deviation of each scaled point from its relative
        ``uncertainty`` (None: no uncertainties, None back), never below
        ``uncertainty`` times :data:`DYNAMIC_RANGE`."""
        if uncertainty is None:
            return None
        return np.asarray(uncertainty, float) * np.maximum(np.abs(scaled), DYNAMIC_RANGE)

    def unscale(self, b: np.ndarray, c: np.ndarray, d: np.ndarray):
        """B, C, D of the scaled model in the data's units."""
        return b * self.input[None, :], self.output[:, None] * c, self.output[:, None] * d * self.input[None, :]


def negligible_channels(level: np.ndarray) -> np.ndarray:
    """Channels below the dynamic range, from the log peak magnitudes ``level`` (p x m,
    -inf for zero): (o, i) is negligible when some 2 x 2 minor puts it and its
    partner (k, j) together more than :data:`DYNAMIC_RANGE` ** 2 below the other
    diagonal, |H_oi| |H_kj| < DYNAMIC_RANGE^2 |H_oj| |H_ki|. Such cross ratios do not
    change under any rescaling of outputs and inputs, so neither does the verdict;
    it singles out the cross terms between decoupled blocks (an x/pitch block's
    couplings to yaw, 1e-15 of both), which no rank-one fit can tell from signal
    since nothing links the blocks' scales. One input (or one output) has no minor:
    then only zeros are negligible."""
    zero = ~np.isfinite(level)
    safe = np.where(zero, 0.0, level)
    # terms[o, k, i, j] = L_kj - L_oj - L_ki, over minors of three nonzero channels
    terms = safe[None, :, None, :] - safe[:, None, None, :] - safe[None, :, :, None]
    usable = ~(zero[None, :, None, :] | zero[:, None, None, :] | zero[None, :, :, None])
    best = np.where(usable, terms, np.inf).min(axis=(1, 3))
    return zero | (safe + best < 2 * np.log(DYNAMIC_RANGE))


def channel_scaling(response: np.ndarray) -> ChannelScaling:
    """The scales of ``response[f, output, input]`` (see the module's docstring)."""
    h = np.asarray(response, complex)
    _, p, m = h.shape
    magnitude = np.where(np.isfinite(h), np.abs(h), 0.0)
    with np.errstate(divide="ignore"):
        level = np.log(magnitude.max(axis=0) if len(h) else np.zeros((p, m)))     # -inf for a channel of zeros
    negligible = negligible_channels(level)
    signal = ~negligible
    design = np.hstack([np.repeat(np.eye(p), m, axis=0), np.tile(np.eye(m), (p, 1))])     # (p m) x (p + m)
    fit = (np.linalg.lstsq(design[signal.ravel()], level[signal], rcond=None)[0] if signal.any()
           else np.zeros(p + m))
    log_out, log_in = fit[:p], fit[p:]
    # an output or input with no signal at all keeps the scale of its largest channel
    for o in np.flatnonzero(~signal.any(axis=1)):
        finite = np.isfinite(level[o])
        log_out[o] = np.max(level[o, finite] - log_in[finite]) if finite.any() else 0.0
    for i in np.flatnonzero(~signal.any(axis=0)):
        finite = np.isfinite(level[:, i])
        log_in[i] = np.max(level[finite, i] - log_out[finite]) if finite.any() else 0.0
    return ChannelScaling(np.exp(log_out), np.exp(log_in), negligible)

"""Complementary filters as a convex problem: fixed poles, free residues.

Every filter of a blend is written on one basis of stable first-order sections,

    H_i(s) = d_i + sum_k c_ik p_k / (s + p_k)

with the poles p_k spaced PER_DECADE to a decade over the band where the sensors'
noises (and weights) have their corners, a decade beyond it each way. The filters sum
to one exactly when sum_i d_i = 1 and sum_i c_ik = 0 for every k, linear constraints,
and each is stable by construction. What a blend is judged by depends only on the
magnitudes |W_i N_i| of the weighted noises: the blended noise's power at f is
sum_i |H_i(f)|^2 |W_i N_i(f)|^2, the square of a norm of a vector affine in (d, c).
So on a frequency grid

- the least peak (H-infinity) is a second-order cone program,
- the least rms (H2, in a band or over all frequencies) a convex quadratic one,
- and the least rms with the peak held within a factor of the least, or with the
  blended noise never above the noisiest sensor at any frequency, the same with cones,

each solved by cvxpy with Clarabel to its global optimum for those poles. The grid
runs a decade beyond the basis each way, with DC and infinite frequency as points of
their own (where the filters are the constants sum_k c_ik + d_i and d_i), so no peak
hides outside it. The design is then judged anew on the fine grid of
:func:`idworkbench.system.blends._norm`, never by the solver's numbers.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import control
import cvxpy as cp
import numpy as np

from ..errors import ModelError
from ..model.filters import TWO_PI

PER_DECADE = 3          # basis poles per decade (5 had gained 0.8 % on a weighted three-sensor blend, at 3 x
                        # the time; 2 had lost 6 %)
GRID_PER_DECADE = 20    # design frequencies per decade (points between them are added where a bound is passed)
BEYOND = 1              # decades of grid beyond the basis each way
PEAK_FACTOR = 1.05      # 'mixed': the peak allowed, times the least peak
TIE = 1e-3              # 'hinf': among designs within this share of the least peak, the least rms
LOWEST_HZ, HIGHEST_HZ = 1e-5, 1e4   # the basis never reaches beyond these


@dataclass(frozen=True)
class Basis:
    """The design's common poles and frequency grid."""

    poles_hz: np.ndarray                # the basis poles (Hz, real, negative half plane at -2 pi f)
    freq_hz: np.ndarray                 # the design grid, with 0 and inf first and last
    phi: np.ndarray                     # [f, 1 + poles] the basis functions' responses (1 first)

    @classmethod
    def over(cls, band_hz: tuple[float, float]) -> Basis:
        lo, hi = max(band_hz[0] / 10, LOWEST_HZ), min(band_hz[1] * 10, HIGHEST_HZ)
        count = int(np.ceil(np.log10(hi / lo) * PER_DECADE)) + 1
        poles = np.logspace(np.log10(lo), np.log10(hi), count)
        inner = np.logspace(np.log10(lo) - BEYOND, np.log10(hi) + BEYOND,
                            int((np.log10(hi / lo) + 2 * BEYOND) * GRID_PER_DECADE) + 1)
        return cls._on(poles, inner)

    @classmethod
    def _on(cls, poles: np.ndarray, inner: np.ndarray) -> Basis:
        count = poles.size
        phi = np.vstack([np.ones(count + 1),                            # DC: every section is 1
                         _sections(poles, inner),
                         np.r_[1.0, np.zeros(count)]])                  # infinity: only d
        return cls(poles, np.r_[0.0, inner, np.inf], phi)

    def refined(self, extra_hz: np.ndarray) -> Basis:
        """The same poles on the grid with ``extra_hz`` (Hz) added: where a design's
        blended noise had passed its bound between the grid's points."""
        return self._on(self.poles_hz, np.unique(np.r_[self.freq_hz[1:-1], extra_hz]))

    @property
    def band_hz(self) -> tuple[float, float]:
        """The lowest and highest pole (Hz): where the rms is taken and crossovers are tried."""
        return float(self.poles_hz[0]), float(self.poles_hz[-1])

    def response(self, freq_hz) -> np.ndarray:
        """[f, 1 + poles] the basis functions at finite frequencies (Hz)."""
        return _sections(self.poles_hz, np.atleast_1d(np.asarray(freq_hz, dtype=float)))

    def filters(self, x: np.ndarray) -> tuple[control.StateSpace, ...]:
        """The filters of coefficient rows x[i] = (d_i, c_i1 ..), as systems sharing
        A and C (the transposed realization: B carries the residues)."""
        p = TWO_PI * self.poles_hz
        a, c = np.diag(-p), p[None, :]
        return tuple(control.ss(a, row[1:, None], c, [[row[0]]]) for row in x)


def _sections(poles_hz: np.ndarray, freq_hz: np.ndarray) -> np.ndarray:
    """[f, 1 + poles]: 1, then p / (s + p) for each pole."""
    s, p = 1j * TWO_PI * freq_hz[:, None], TWO_PI * poles_hz[None, :]
    return np.hstack([np.ones((freq_hz.size, 1)), p / (s + p)])


def corners_hz(systems: Sequence[control.StateSpace]) -> list[float]:
    """The frequencies (Hz) of the poles and zeros of one-output systems (each input's
    zeros), where a noise or a weight changes slope."""
    out = []
    for sys in systems:
        if not sys.nstates:
            continue
        out += list(np.abs(np.linalg.eigvals(sys.A)) / TWO_PI)
        for j in range(sys.ninputs):
            zeros = control.zeros(control.ss(sys.A, sys.B[:, [j]], sys.C, sys.D[:, [j]]))
            out += list(np.abs(zeros[np.isfinite(zeros)]) / TWO_PI)
    return [f for f in out if f > 0]


def grid_weights(freq_hz: np.ndarray, band_weight: np.ndarray | None) -> np.ndarray:
    """Trapezoid weights of the finite inner points for 2 int power df (0 at DC and
    infinity), times a band's |B|^2 if given: sum w_f power_f is the squared H2 norm."""
    f = freq_hz[1:-1]
    w = np.zeros(freq_hz.size)
    w[1:-1] = np.gradient(f) * 2        # central differences: the trapezoid rule on a log grid
    return w if band_weight is None else w * band_weight


def solve(basis: Basis, magnitude: np.ndarray, *, objective: str, h2_weights: np.ndarray,
          peak_factor: float = PEAK_FACTOR, cap: np.ndarray | None = None) -> tuple[np.ndarray, float]:
    """The coefficients (rows per sensor) of the filters for the weighted noises'
    ``magnitude`` [sensor, f] on the basis's grid, for 'hinf' (the least peak, then
    the least rms within TIE of it), 'mixed' (the least rms with the peak within
    ``peak_factor`` of the least), or 'h2' (the least rms, with the blended noise at
    most ``cap`` [f] if given). Returns the coefficients and the least peak found (nan
    for 'h2', in the units of ``magnitude``)."""
    n_sensors, n_coef = magnitude.shape[0], basis.phi.shape[1]
    scale = float(np.max(magnitude))
    m = magnitude / scale
    y = cp.Variable((n_sensors, n_coef))
    complementary = [cp.sum(y, axis=0) == np.r_[1.0, np.zeros(n_coef - 1)]]
    re, im = basis.phi.real, basis.phi.imag
    v = cp.vstack([cp.multiply(m[i], re @ y[i]) for i in range(n_sensors)]
                  + [cp.multiply(m[i], im @ y[i]) for i in range(n_sensors)])     # [2 sensors, f]
    blended = cp.norm(v, 2, axis=0)                                               # |blended noise| at each f
    # the H2 norm as a cone, not its square: squared, the objective's scale (1e-9) had failed Clarabel
    h2 = cp.norm(cp.vec(cp.multiply(v, np.sqrt(h2_weights / np.max(h2_weights))[None, :]), order="F"), 2)
    least = np.nan
    if objective in ("hinf", "mixed"):
        t = cp.Variable()
        _solved(cp.Problem(cp.Minimize(t), complementary + [blended <= t]))
        least = float(t.value)
        allowed = least * (1 + TIE if objective == "hinf" else peak_factor)
        _solved(cp.Problem(cp.Minimize(h2), complementary + [blended <= allowed]))
    else:
        bound = [] if cap is None else [blended <= cap / scale]
        _solved(cp.Problem(cp.Minimize(h2), complementary + bound))
    x = y.value.copy()
    x[-1] = np.r_[1.0, np.zeros(n_coef - 1)] - x[:-1].sum(axis=0)      # complementary to rounding, not to the
                                                                        # solver's tolerance
    return x, least * scale


def _solved(problem: cp.Problem) -> None:
    try:
        problem.solve(solver=cp.CLARABEL)
    except cp.error.SolverError as err:
        raise ModelError(f"the blend's convex design failed in Clarabel: {err}",
                         expected="noises whose ASDs are within the ranges a design takes") from None
    if problem.status not in ("optimal", "optimal_inaccurate"):
        raise ModelError(f"the blend's convex design ended '{problem.status}'",
                         expected="noises whose ASDs are within the ranges a design takes")

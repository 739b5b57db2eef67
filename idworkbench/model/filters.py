"""Linear filters as instrument scientists write them: roots in Hz, resonances as (f, Q).

A :class:`Filter` is ``gain * prod(zero factors) / prod(pole factors)`` with factors
normalized to one at DC (the 'n' convention of LIGO's Foton)::

    real root at f > 0 Hz        1 + s / (2 pi f)          (a pole there is a low-pass)
    root at f = 0                s / (2 pi)                 (a differentiator or integrator,
                                                             unity at 1 rad/s / 2 pi = 1 Hz)
    resonant pair (f, Q)         1 + s / (2 pi f Q) + s^2 / (2 pi f)^2

so ``gain`` is the DC gain (or, with roots at zero, the gain at 1 Hz of that power of s).
"""

from __future__ import annotations

from dataclasses import dataclass

import control
import numpy as np

from ..errors import ModelError

TWO_PI = 2 * np.pi


@dataclass(frozen=True)
class Filter:
    """A rational filter: roots in Hz, resonant pairs as (f Hz, Q)."""

    gain: float = 1.0
    zeros_hz: tuple[float, ...] = ()
    poles_hz: tuple[float, ...] = ()
    resonant_zeros: tuple[tuple[float, float], ...] = ()
    resonant_poles: tuple[tuple[float, float], ...] = ()

    def polynomials(self) -> tuple[np.ndarray, np.ndarray]:
        """Numerator and denominator in s (highest power first)."""
        num = np.array([self.gain], dtype=float)
        den = np.array([1.0])
        for f in self.zeros_hz:
            num = np.polymul(num, _real_factor(f))
        for f in self.poles_hz:
            den = np.polymul(den, _real_factor(f))
        for f, q in self.resonant_zeros:
            num = np.polymul(num, _resonant_factor(f, q))
        for f, q in self.resonant_poles:
            den = np.polymul(den, _resonant_factor(f, q))
        return num, den

    @property
    def relative_degree(self) -> int:
        """Poles minus zeros: >= 0 is proper; -1 needs a velocity signal."""
        return (len(self.poles_hz) + 2 * len(self.resonant_poles)
                - len(self.zeros_hz) - 2 * len(self.resonant_zeros))

    def response(self, freq_hz: np.ndarray) -> np.ndarray:
        """Complex response at the given frequencies (Hz)."""
        num, den = self.polynomials()
        s = 1j * TWO_PI * np.asarray(freq_hz, dtype=float)
        return np.polyval(num, s) / np.polyval(den, s)

    def times(self, other: Filter | StateSpaceFilter) -> Filter | StateSpaceFilter:
        """The product; identical zero and pole factors cancel exactly (a geophone's
        calibration filter undoing its proof-mass resonance leaves no states behind).
        With a filter given by its matrices, the product is one too."""
        if isinstance(other, StateSpaceFilter):
            return other.times(self)           # SISO factors commute
        zeros, poles = _cancel(self.zeros_hz + other.zeros_hz, self.poles_hz + other.poles_hz)
        rzeros, rpoles = _cancel(self.resonant_zeros + other.resonant_zeros,
                                 self.resonant_poles + other.resonant_poles)
        return Filter(self.gain * other.gain, zeros, poles, rzeros, rpoles)

    def statespace(self) -> control.StateSpace:
        """A proper filter as a minimal state-space system (controllable canonical form)."""
        return control.ss(*self.matrices())

    def matrices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(A, B, C, D) of :meth:`statespace`, without building a python-control object
        (models are rebuilt hundreds of times in a fit)."""
        if self.relative_degree < 0:
            raise ModelError(f"filter {self} is improper (more zeros than poles)")
        num, den = self.polynomials()
        return _canonical(num, den)


@dataclass(frozen=True)
class StateSpaceFilter:
    """A SISO filter given by its state-space matrices (a control law designed
    elsewhere, e.g. by :mod:`synthesis`): x' = a x + b u, y = c x + d u."""

    a: tuple[tuple[float, ...], ...]
    b: tuple[tuple[float, ...], ...]
    c: tuple[tuple[float, ...], ...]
    d: tuple[tuple[float, ...], ...]
    gain: float = 1.0     # what it counts for in a bank's geometry: the product of the gains of
                          # the factors given as roots (a transducer's own gain); the matrices
                          # hold the whole response

    @property
    def relative_degree(self) -> int:
        return 0          # proper by construction

    def times(self, other: Filter | StateSpaceFilter) -> StateSpaceFilter:
        """The series connection with ``other`` (a proper filter of either form)."""
        a1, b1, c1, d1 = self.matrices()
        a2, b2, c2, d2 = other.matrices()
        n1, n2 = len(a1), len(a2)
        a = np.block([[a1, np.zeros((n1, n2))], [b2 @ c1, a2]])
        b = np.vstack([b1, b2 @ d1])
        c = np.hstack([d2 @ c1, c2])
        as_tuples = lambda m: tuple(tuple(float(x) for x in row) for row in m)
        return StateSpaceFilter(as_tuples(a), as_tuples(b), as_tuples(c), as_tuples(d2 @ d1),
                                self.gain * other.gain)

    def statespace(self) -> control.StateSpace:
        return control.ss(*self.matrices())

    def matrices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        n = len(self.a)
        if n == 0:
            return np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), np.array(self.d, dtype=float).reshape(1, 1)
        return tuple(np.array(m, dtype=float).reshape(shape) for m, shape in
                     ((self.a, (n, n)), (self.b, (n, 1)), (self.c, (1, n)), (self.d, (1, 1))))

    def response(self, freq_hz: np.ndarray) -> np.ndarray:
        return self.statespace().horner(1j * TWO_PI * np.asarray(freq_hz, dtype=float))[0, 0]


def _cancel(zeros: tuple, poles: tuple) -> tuple[tuple, tuple]:
    poles = list(poles)
    kept = []
    for z in zeros:
        if z in poles:
            poles.remove(z)
        else:
            kept.append(z)
    return tuple(kept), tuple(poles)


def _real_factor(f: float) -> np.ndarray:
    if f < 0:
        raise ModelError(f"root frequency {f} Hz is negative; use a positive frequency for a "
                         "left-half-plane root")
    return np.array([1 / TWO_PI, 0.0]) if f == 0 else np.array([1 / (TWO_PI * f), 1.0])


def _resonant_factor(f: float, q: float) -> np.ndarray:
    if not (f > 0 and q > 0):
        raise ModelError(f"resonance (f={f} Hz, Q={q}) needs f > 0 and Q > 0")
    w = TWO_PI * f
    return np.array([1 / w ** 2, 1 / (w * q), 1.0])


def _canonical(num: np.ndarray, den: np.ndarray):
    """(A, B, C, D) of num / den in controllable canonical form, balanced: canonical
    forms of high-order filters are badly scaled."""
    import scipy.linalg
    num = np.atleast_1d(np.trim_zeros(num, "f")) if np.any(num) else np.array([0.0])
    lead = den[0]
    num, den = num / lead, den / lead
    n = len(den) - 1
    if n == 0:
        return np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), np.array([[num[-1]]])
    num = np.concatenate([np.zeros(n + 1 - len(num)), num])
    d = num[0]
    c = (num[1:] - d * den[1:])[::-1][None, :]
    a = np.zeros((n, n))
    a[:-1, 1:] = np.eye(n - 1)
    a[-1, :] = -den[1:][::-1]
    b = np.zeros((n, 1))
    b[-1, 0] = 1.0
    _, (scale, _) = scipy.linalg.matrix_balance(a, permute=False, separate=True)
    return a / scale[:, None] * scale[None, :], b / scale[:, None], c * scale[None, :], np.array([[d]])


def complementary_pair(crossover_hz: float, order: int = 2) -> tuple[control.StateSpace, control.StateSpace]:
    """Low- and high-pass filters that add up to exactly one: L(s) + H(s) = 1.

    L = N(s) / (1 + s/w)^(2k-1) where N holds the lowest k terms of the binomial
    expansion of (1 + s/w)^(2k-1), so L is flat to order k at DC and falls as s^-k
    above the crossover, and H = 1 - L starts as s^k (k = ``order``).
    Used to blend a low-frequency position sensor with a high-frequency inertial one."""
    if order < 1:
        raise ModelError("blend order must be at least 1")
    w = TWO_PI * crossover_hz
    n = 2 * order - 1
    full = np.poly1d([1 / w, 1.0]) ** n                      # (1 + s/w)^n
    coeffs = full.coeffs                                      # highest power first
    low_num = coeffs.copy()
    low_num[: n + 1 - order] = 0.0                            # keep the lowest `order` terms
    high_num = coeffs - low_num
    return control.ss(*_canonical(low_num, coeffs)), control.ss(*_canonical(high_num, coeffs))

"""Frequency-domain subspace identification by observability range space extraction.

From samples H(j w_k) of a MIMO transfer function at arbitrary frequencies, a
continuous-time state-space model (A, B, C, D) of a chosen order n:

1. The frequencies are mapped to the unit circle by the bilinear (Cayley) map
   z = (alpha + j w) / (alpha - j w), which keeps the data matrices well conditioned
   (raw powers of j w span many decades); alpha is the geometric centre of the band.
2. With q > n block rows, the data matrices
       G = [z_k^i H_k]  (i < q, stacked),   W = [z_k^i I]
   are formed, their real and imaginary parts side by side; the component of G
   orthogonal to W (from an LQ factorization) has the extended observability matrix
   as its dominant left singular subspace (McKelvey, Akcay & Ljung 1996; Liu,
   Jacques & Miller 1994); with uncertainties, the SVD is of L^-1 G_perp, L L^T the
   noise covariance of G's rows (McKelvey's weighted subspace).
3. C is its first block row, A_d solves the shift equation in least squares.
4. B_d and D_d follow from linear least squares on H_k = D + C (z_k I - A_d)^-1 B, each
   point weighted by 1 / its noise when uncertainties are given; then C and D are
   refitted for that B, and B and D again (:mod:`sysid.realization`). Where that
   rank-one realization of A_d's poles misses the noise, they can be realized from
   their free residues instead, each at the rank it needs (:meth:`Projection.model`).
All of it on the data scaled channel by channel (:mod:`sysid.scaling`), so that the
model does not depend on units or on how many decades separate the channels.
5. The discrete model is mapped back: A = alpha (A_d - I)(A_d + I)^-1, and so on.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
from threadpoolctl import threadpool_limits

from .errors import IdentificationError
from .realization import alternate, residue_realization
from .scaling import ChannelScaling, channel_scaling

PHYSICAL_DAMPING = 0.4    # damping ratio below which a stable pole can be a mechanical mode (the
                          # quad's damped top-mass modes reach 0.35)
MIN_PRESENCE = 4          # orders a physical pole recurs at, at least ...
LONG_LIVED = 1 / 3        # ... and from where it first appears, this fraction of the diagram's orders
STEADY = 3e-4             # ... and its frequency steady to this over the upper half of them: the
                          # median relative deviation from their median (robust to the few orders
                          # at which a spurious neighbour pulls a true mode)
REALIZATION_SWEEPS = 1    # weighted C refits after the subspace step's (sysid.realization)


@dataclass(frozen=True)
class Identified:
    """A continuous-time model identified from frequency-response data."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    singular_values: np.ndarray    # of the projected data matrix: the order is where they drop
    alpha: float                   # the bilinear map's centre, rad/s
    sample_rate: float | None = None         # for a model of sampled data: Hz
    discrete: tuple | None = None            # its discrete (A, B, C, D); A, B, C, D are the
                                             # zero-order-hold equivalent continuous model

    @property
    def order(self) -> int:
        return self.A.shape[0]

    def poles(self) -> np.ndarray:
        return np.linalg.eigvals(self.A)

    def response(self, freqs_hz: np.ndarray) -> np.ndarray:
        """H[f, output, input] at ``freqs_hz``: in s, or in z for a model of sampled data."""
        w = 2j * np.pi * np.asarray(freqs_hz, float)
        a, b, c, d = self.discrete if self.discrete is not None else (self.A, self.B, self.C, self.D)
        x = np.exp(w / self.sample_rate) if self.discrete is not None else w
        lam, v = np.linalg.eig(a)
        cv, vb = c @ v, np.linalg.solve(v, b)
        return (cv[None] / (x[:, None, None] - lam[None, None, :])) @ vb + d[None]

    def to_statespace(self, inputs=None, outputs=None):
        """The model as a python-control StateSpace (continuous; for sampled data, the
        zero-order-hold equivalent)."""
        import control
        return control.ss(self.A, self.B, self.C, self.D, inputs=inputs, outputs=outputs)

    def to_dict(self) -> dict:
        return {"A": self.A.tolist(), "B": self.B.tolist(), "C": self.C.tolist(), "D": self.D.tolist(),
                "order": self.order, "sample_rate": self.sample_rate}


def identify(freqs_hz: np.ndarray, response: np.ndarray, order: int, *, block_rows: int | None = None,
             uncertainty: np.ndarray | None = None, stable: bool = False,
             sample_rate: float | None = None, weighting: str = "covariance",
             residue_ranks: bool = False) -> Identified:
    """A model of ``order`` states from ``response[f, output, input]`` at ``freqs_hz``.

    ``block_rows`` (q): the observability matrix has q p rows and needs q p > order
    and q >= 2; more rows average more noise and cost more. The default,
    max(ceil(2 order / p) + 1, order / 3 + 1), found all ten steady DaISy subframe modes
    at order 40 where q = 4 found six and q = 80 took 12x longer.
    ``uncertainty``: relative standard uncertainty per point, for weighting; ``weighting``:
    'covariance' (the default: each output's noise counts apart, McKelvey's weighted
    subspace) or 'scalar' (one weight per frequency), see :meth:`Projection.of`.
    ``stable``: reflect unstable poles into the stable half-plane before B and D are fitted.
    ``sample_rate``: the data come from a sampled system (a digital measurement of a
    plant behind a zero-order hold, as DaISy's): identify exactly on z = exp(j w T)
    instead of the bilinear map, and give the continuous model through the matrix
    logarithm (poles s = log(z) / T). ``residue_ranks``: realize the poles at their
    residues' ranks (:meth:`Projection.model`)."""
    h = np.asarray(response, dtype=complex)
    q = block_rows or default_block_rows(order, h.shape[1])
    if q * h.shape[1] <= order:
        raise IdentificationError(f"block_rows = {q} with {h.shape[1]} outputs cannot hold {order} states "
                                  "(need q p > order)")
    _check_support(order, q, len(freqs_hz))
    return Projection.of(freqs_hz, h, q, uncertainty, sample_rate, weighting).model(order, stable, residue_ranks)


def default_block_rows(order: int, outputs: int) -> int:
    return max(int(np.ceil(2 * order / outputs)) + 1, order // 3 + 1)


def _check_support(order: int, block_rows: int, frequencies: int) -> None:
    """The projection needs more frequencies (each a complex equation) than block
    rows; an order the data cannot support is refused before any work."""
    if order < 1:
        raise IdentificationError(f"order {order}: a model needs at least one state")
    if block_rows >= frequencies:
        raise IdentificationError(f"order {order} needs {block_rows} block rows, more than the data's {frequencies} "
                         "frequencies support (fewer states, or more frequencies)")


@dataclass(frozen=True)
class Projection:
    """The data projected once: its left singular vectors hold the observability range
    of every order up to q p, so a stabilization diagram needs only one SVD. The data
    are held in scaled units (:mod:`sysid.scaling`), ``noise`` is their absolute
    standard deviation there (None: unweighted)."""

    z: np.ndarray
    response: np.ndarray
    noise: np.ndarray | None
    scaling: ChannelScaling
    alpha: float
    block_rows: int
    left: np.ndarray               # left singular vectors of the projected G
    singular_values: np.ndarray
    sample_rate: float | None = None

    @classmethod
    def of(cls, freqs_hz, h: np.ndarray, q: int, uncertainty=None, sample_rate: float | None = None,
           weighting: str = "covariance") -> Projection:
        """``weighting``: how the uncertainties weigh the projection: 'scalar' (one
        weight per frequency, the RMS absolute uncertainty over the channels), or
        'covariance' (also the noise covariance of G's rows, McKelvey's weighted
        subspace: the SVD of L^-1 G_perp with L L^T that covariance, each output's
        noise level then counting apart)."""
        if weighting not in ("scalar", "covariance"):
            raise IdentificationError(f"unknown weighting {weighting!r}: 'scalar' or 'covariance'")
        w = 2 * np.pi * np.asarray(freqs_hz, dtype=float)
        nf, p, m = h.shape
        if q < 2:
            raise IdentificationError("block_rows must be at least 2")
        alpha = float(np.exp(np.mean(np.log(w[w > 0])))) if np.any(w > 0) else 1.0
        if sample_rate is not None and np.any(w >= np.pi * sample_rate):
            raise IdentificationError(f"frequencies at or above Nyquist ({sample_rate / 2:g} Hz) for sampled data")
        z = np.exp(1j * w / sample_rate) if sample_rate else (alpha + 1j * w) / (alpha - 1j * w)
        scaling = channel_scaling(h)
        hs = scaling.scale(h)
        noise = scaling.noise(hs, uncertainty)
        weight = _weights(noise, nf)                        # one scalar per frequency
        # Data matrices: frequency k contributes columns [z^i H_k] and [z^i I_m], i < q.
        powers = z[None, :] ** np.arange(q)[:, None]        # q x nf
        g = (powers[:, None, :, None] * (weight[:, None, None] * hs).transpose(1, 0, 2)[None]).reshape(q * p, nf * m)
        wm = (powers[:, None, :, None] * (weight[:, None, None] * np.eye(m)[None, :, :]).transpose(1, 0, 2)[None]
              ).reshape(q * m, nf * m)
        stacked = np.vstack([np.hstack([wm.real, wm.imag]), np.hstack([g.real, g.imag])])
        # LQ factorization: the G rows' part orthogonal to the W rows is the lower-right block
        r = np.linalg.qr(stacked.T, mode="r").T
        projected = r[q * m:, q * m:]
        if weighting == "covariance" and noise is not None:
            chol = np.linalg.cholesky(_row_covariance(noise, weight, powers))
            u, sv, _ = np.linalg.svd(scipy.linalg.solve_triangular(chol, projected, lower=True))
            u = np.linalg.qr(chol @ u)[0]                  # an orthonormal basis of the same ranges
        else:
            u, sv, _ = np.linalg.svd(projected)
        return cls(z, hs, noise, scaling, alpha, q, u, sv, sample_rate)

    def _shift(self, order: int):
        """The discrete A and C of ``order`` states from the observability matrix."""
        p = self.response.shape[1]
        observability = self.left[:, :order]
        return np.linalg.lstsq(observability[:-p], observability[p:], rcond=None)[0], observability[:p]

    def poles(self, order: int) -> list[Pole]:
        """The continuous poles of ``order`` states (upper half-plane and real), with
        their shapes at the outputs in the data's units."""
        a_d, c_d = self._shift(order)
        mu, v = np.linalg.eig(a_d)
        lam = np.log(mu.astype(complex)) * self.sample_rate if self.sample_rate else self.alpha * (mu - 1) / (mu + 1)
        shapes = self.scaling.output[:, None] * (c_d @ v)
        return [Pole(frequency, damping, shapes[:, k] / max(np.linalg.norm(shapes[:, k]), 1e-300))
                for k, frequency, damping in _by_frequency(lam)]

    def model(self, order: int, stable: bool = False, residue_ranks: bool = False) -> Identified:
        """The model of ``order`` states: the shift equation's A and C, then B and D
        fitted and C refitted (:func:`sysid.realization.alternate`). With
        ``residue_ranks``, the same poles realized from their free residues, each at
        the rank the data ask for (:func:`sysid.realization.residue_realization`): a
        model with more states than poles where a pole's residue is not rank one."""
        a_d, c_d = self._shift(order)
        if stable:
            a_d = _reflect_unstable(a_d)
        w = np.ones(self.response.shape) if self.noise is None else 1.0 / np.maximum(self.noise, 1e-300)
        if residue_ranks:
            a_d, b_d, c_d, d_d = residue_realization(np.linalg.eigvals(a_d), self.z, self.response, w,
                                                     ~self.scaling.negligible, REALIZATION_SWEEPS)
        else:
            b_d, c_d, d_d = alternate(a_d, c_d, self.z, self.response, w, REALIZATION_SWEEPS)
        b_d, c_d, d_d = self.scaling.unscale(b_d, c_d, d_d)
        if self.sample_rate:
            a, b, c, d = zoh_continuous(a_d, b_d, c_d, d_d, self.sample_rate)
            return Identified(a, b, c, d, self.singular_values, self.alpha, self.sample_rate,
                              (a_d, b_d, c_d, d_d))
        a, b, c, d = _to_continuous(a_d, b_d, c_d, d_d, self.alpha)
        return Identified(a, b, c, d, self.singular_values, self.alpha)


def _row_covariance(noise: np.ndarray, weight: np.ndarray, powers: np.ndarray) -> np.ndarray:
    """The real part of the noise covariance of G's q p rows (power-major), for
    independent noise of standard deviation ``noise`` on every point, under the scalar
    column weights: row (i, o) and row (i', o) share sum_k w_k^2 v_ko z_k^i conj(z_k^i'),
    different outputs nothing."""
    nf, p, m = noise.shape
    q = powers.shape[0]
    with np.errstate(invalid="ignore"):
        var = np.nan_to_num(weight[:, None] ** 2 * np.sum(noise ** 2, axis=2), posinf=0.0)
    per_output = np.einsum("ik,ko,jk->oij", powers, var, powers.conj()).real            # (p, q, q)
    full = np.zeros((q, p, q, p))
    for o in range(p):
        full[:, o, :, o] = per_output[o]
    full = full.reshape(q * p, q * p)
    return full + 1e-12 * np.trace(full) / len(full) * np.eye(len(full))


def _weights(noise: np.ndarray | None, frequencies: int) -> np.ndarray:
    """One weight per frequency: 1 / the RMS absolute noise over the channels."""
    if noise is None:
        return np.ones(frequencies)
    absolute = np.sqrt(np.mean(noise ** 2, axis=(1, 2)))
    return 1.0 / np.maximum(absolute, 1e-300 + 1e-12 * np.max(absolute))


def _reflect_unstable(a_d: np.ndarray) -> np.ndarray:
    lam, v = np.linalg.eig(a_d)
    outside = np.abs(lam) > 1
    if not outside.any():
        return a_d
    lam = np.where(outside, 1 / np.conj(lam), lam)
    return np.real(v @ np.diag(lam) @ np.linalg.inv(v))


def _to_continuous(a_d, b_d, c_d, d_d, alpha):
    n = a_d.shape[0]
    inv = np.linalg.inv(a_d + np.eye(n))
    root = np.sqrt(2 * alpha)
    return (alpha * (a_d - np.eye(n)) @ inv, root * inv @ b_d, root * c_d @ inv, d_d - c_d @ inv @ b_d)


def zoh_continuous(a_d, b_d, c_d, d_d, fs):
    """The continuous model whose zero-order-hold sampling at fs is (A_d, B_d, C_d, D_d):
    A = fs logm(A_d), B = (A_d - I)^-1 A B_d (a real model when no pole of A_d is on the
    negative real axis, which a sampled physical mode below Nyquist never is)."""
    n = a_d.shape[0]
    a = np.real_if_close(scipy.linalg.logm(a_d) * fs, tol=1e6)
    b = np.linalg.solve(a_d - np.eye(n), a @ b_d)
    return np.real(a), np.real(b), c_d, d_d


@dataclass(frozen=True)
class Mode:
    frequency_hz: float
    damping_ratio: float
    shape: np.ndarray        # at the outputs, complex, unit norm
    residue: np.ndarray      # output x input residue matrix of the pole
    frequency_sigma_hz: float = float("nan")     # standard uncertainties (sysid.refine)
    damping_sigma: float = float("nan")


def _by_frequency(lam: np.ndarray):
    """(index, frequency Hz, damping ratio) of each pole in the upper half-plane or
    on the real axis, by increasing frequency."""
    for k in np.argsort(np.abs(lam)):
        if lam[k].imag >= 0:
            wn = abs(lam[k])
            yield k, wn / (2 * np.pi), -lam[k].real / wn if wn > 0 else np.nan


def modal_parameters(model: Identified) -> list[Mode]:
    """One mode per distinct complex pole pair (and per real pole), sorted by
    frequency. A pole realized at a residue of rank r (r copies of it in A,
    :func:`sysid.realization.residue_realization`) is one mode: its residue is the
    copies' sum, its shape that residue's dominant output direction."""
    lam, v = np.linalg.eig(model.A)
    left = np.linalg.inv(v)
    modes, taken = [], np.zeros(len(lam), bool)
    for k, frequency, damping in _by_frequency(lam):
        if taken[k]:
            continue
        copies = np.flatnonzero(~taken & _copies(lam, k))
        taken[copies] = True
        residue = (model.C @ v[:, copies]) @ (left[copies] @ model.B)
        shape = np.linalg.svd(residue)[0][:, 0] if len(copies) > 1 else model.C @ v[:, k]
        norm = np.linalg.norm(shape)
        modes.append(Mode(frequency, damping, shape / norm if norm > 0 else shape, residue))
    return modes


def _copies(lam: np.ndarray, k: int) -> np.ndarray:
    """Which eigenvalues are copies of ``lam[k]`` (one pole realized several times)."""
    return np.abs(lam - lam[k]) <= 1e-10 * max(abs(lam[k]), 1e-300)


def distinct_poles(lam: np.ndarray) -> np.ndarray:
    """Indices of the first of each pole's copies in ``lam``, in order."""
    first = []
    for k in range(len(lam)):
        if not any(_copies(lam, k)[j] for j in first):
            first.append(k)
    return np.array(first, int)


@dataclass(frozen=True)
class Pole:
    """A pole of one order of the stabilization diagram, with its shape at the outputs
    from the observability matrix alone (no B, D fit: the diagram's orders cost an
    eigenvalue problem each)."""

    frequency_hz: float
    damping_ratio: float
    shape: np.ndarray


@dataclass(frozen=True)
class StablePole:
    """A pole seen across orders: its frequency and damping at the highest order, and
    their spread (standard deviation) over the orders it was seen at, an uncertainty
    of the identification itself."""

    frequency_hz: float
    damping_ratio: float
    orders: tuple[int, ...]       # the orders at which it appeared
    physical: bool
    frequency_spread_hz: float = float("nan")
    damping_spread: float = float("nan")
    frequencies_hz: tuple[float, ...] = ()     # at each of its orders

    @property
    def settled_hz(self) -> float:
        """Where it settled: the median of its frequencies over the upper half of its
        orders (less pulled by a spurious neighbour at one order than any one pole)."""
        return _settled(self.frequencies_hz)[0] if self.frequencies_hz else self.frequency_hz

    def frequency_at(self, order: int) -> float:
        """Its frequency in the model of ``order`` (NaN where it was not seen)."""
        return self.frequencies_hz[self.orders.index(order)] if order in self.orders else float("nan")


@dataclass(frozen=True)
class Stabilization:
    """Identified poles against model order, with the physical ones told apart; the
    model of any of its orders from the one projection."""

    orders: list[int]
    poles: list[list[Pole]]       # per order
    clusters: list[StablePole]
    projection: Projection

    def physical(self) -> list[StablePole]:
        return [c for c in self.clusters if c.physical]

    def model(self, order: int, residue_ranks: bool = False, stable: bool = False) -> Identified:
        if order not in self.orders:
            raise IdentificationError(f"order {order} is not in the diagram's orders {self.orders[0]}-{self.orders[-1]}")
        return self.projection.model(order, stable, residue_ranks)

    def to_dict(self) -> dict:
        return {"orders": list(self.orders),
                "poles": [{"frequency_hz": c.frequency_hz, "damping_ratio": c.damping_ratio,
                           "orders": list(c.orders), "physical": c.physical,
                           "frequency_spread_hz": _finite(c.frequency_spread_hz),
                           "damping_spread": _finite(c.damping_spread)} for c in self.clusters]}

    def plot(self, path=None, band_hz: tuple[float, float] | None = None):
        """Poles against model order: physical ones (recurring, stable) filled, spurious
        ones as small crosses; the singular values that suggest the order beside them.
        Returns the matplotlib figure; saved to ``path`` when one is given."""
        from matplotlib.figure import Figure
        fig = Figure(figsize=(7.0, 6.4), layout="constrained")
        ax, sv = fig.subplots(2, 1)
        for order, poles in zip(self.orders, self.poles):
            f = np.array([pole.frequency_hz for pole in poles])
            if band_hz:
                f = f[(f >= band_hz[0]) & (f <= band_hz[1])]
            ax.plot(f, np.full(len(f), order), "x", color="0.6", ms=3)
        for c in self.physical():
            ax.plot([c.frequency_hz] * len(c.orders), c.orders, "o", color="tab:blue", ms=4)
        ax.plot([], [], "o", color="tab:blue", label="physical (recurring)")
        ax.plot([], [], "x", color="0.6", label="spurious")
        ax.set_xlabel("frequency [Hz]")
        ax.set_ylabel("model order")
        ax.legend(fontsize="small", loc="upper left")
        ax.grid(True, alpha=0.3)
        values = self.projection.singular_values[:2 * self.orders[-1]]
        sv.semilogy(np.arange(1, len(values) + 1), values / values[0], ".-", color="tab:blue")
        sv.set_xlabel("singular value index")
        sv.set_ylabel("singular value (relative)")
        sv.grid(True, which="both", alpha=0.3)
        if path is not None:
            fig.savefig(path, dpi=130)
        return fig


def _settled(frequencies) -> tuple[float, float]:
    """The median of the upper half of a pole's frequencies across orders, and their
    median relative deviation from it."""
    upper = np.asarray(frequencies[len(frequencies) // 2:], float)
    centre = float(np.median(upper))
    return centre, float(np.median(np.abs(upper / centre - 1)))


def _finite(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def mac(a: np.ndarray, b: np.ndarray) -> float:
    """Modal assurance criterion of two complex shapes: 1 for the same shape."""
    return float(abs(np.vdot(a, b)) ** 2 / (np.vdot(a, a).real * np.vdot(b, b).real))


def stabilization(freqs_hz, response, orders, *, uncertainty=None, frequency_tolerance=0.01,
                  damping_tolerance=0.5, mac_threshold=0.9, presence=0.5,
                  sample_rate: float | None = None, weighting: str = "covariance") -> Stabilization:
    """Identify at each order and cluster the poles: a pole is physical when it is
    in the data's band, stable (damping below :data:`PHYSICAL_DAMPING`, and positive
    or within the data's resolution of zero), recurs within ``frequency_tolerance``
    (and its damping within ``damping_tolerance``, relative: damping estimates move
    more than frequencies, or within the resolution) with a shape of MAC above
    ``mac_threshold`` (at each order every cluster takes the nearest pole that joins
    it, nearest pairs first: on the quad measured far from its model a spurious pole
    met first had taken over the test mass's x mode from order 56 up, and the mode's
    own track was cut in two), at least :data:`MIN_PRESENCE` times (``presence`` of a
    diagram of fewer orders) and in at least ``presence``
    of the orders from the first it appeared at to the highest, and stays: that span
    is at least :data:`LONG_LIVED` of the diagram, and it is seen at one of the three
    highest orders, with a frequency steady to :data:`STEADY` over the upper half
    of its orders. A mode that needs many states appears late and stays; the
    spurious poles every order produces do not recur, and those that an order well
    above the system's fits to the noise come late and go (on quad2005_damped, 6
    drives to 24 motions, orders 2-100: the true modes from order 12-48 to 100, 27-45
    times; spurious ones from 58-92, 4-16 times).

    The resolution is the damping that moves the response at the line nearest a peak
    by the data's median relative uncertainty, sigma spacing / (2 f): a mode less
    damped than that (quad2005_damped's PUM bounce, damping 1.5e-7 at 8.76 Hz, against
    2.4e-5 at 800 lines over 0.2-10 Hz and 1 % noise) has its frequency measured and
    its damping not, and its damping spread is at least the resolution.

    The many small problems run with one BLAS thread: a threaded BLAS slows them on a
    shared machine (the DaISy subframe, orders 10-60, 2 cores with a test run beside
    it: 17.2 s with one thread, 64.8 s with two)."""
    with threadpool_limits(limits=1, user_api="blas"):
        return _stabilization(freqs_hz, response, list(orders), uncertainty, frequency_tolerance, damping_tolerance,
                              mac_threshold, presence, sample_rate, weighting)


def _stabilization(freqs_hz, response, orders, uncertainty, frequency_tolerance, damping_tolerance,
                   mac_threshold, presence, sample_rate, weighting) -> Stabilization:
    h = np.asarray(response, dtype=complex)
    band = (float(np.min(freqs_hz)), float(np.max(freqs_hz)))      # a pole outside it is not physical
    q = default_block_rows(max(orders), h.shape[1])
    _check_support(max(orders), q, len(freqs_hz))
    projection = Projection.of(freqs_hz, h, q, uncertainty, sample_rate, weighting)
    poles = [[pole for pole in projection.poles(n) if pole.frequency_hz > 0] for n in orders]
    f = np.sort(np.asarray(freqs_hz, float))
    spacing = np.diff(f) if len(f) > 1 else np.ones(1)
    noise = float(np.median(uncertainty)) if uncertainty is not None else 0.0

    def resolution(pole: Pole) -> float:
        """The damping the data cannot tell from zero: at the line nearest a peak (half
        a spacing off) damping moves the response by 2 zeta f / spacing, relative."""
        local = float(np.interp(pole.frequency_hz, f[:-1] if len(f) > 1 else f, spacing))
        return noise * local / (2 * pole.frequency_hz)

    def narrow(pole: Pole) -> float:
        """Where a peak is narrower than the lines (half-power width 2 zeta f below the
        spacing), the orders of the diagram, not yet at the noise, pin its damping no
        better than that: spacing / (2 f). Such a mode's track is kept whole to that
        (a quad of another design, an undamped 9.6 Hz mode 680 times above the noise:
        dampings 2.1e-4, -3.2e-5, 3.9e-5 at successive orders had cut it in three).
        Called physical it is only down to minus the noise's resolution: down to minus
        this, the lossless quad's 300 lines had given two more physical modes beside
        true ones."""
        local = float(np.interp(pole.frequency_hz, f[:-1] if len(f) > 1 else f, spacing))
        width = local / (2 * pole.frequency_hz)
        return width if abs(pole.damping_ratio) < width else 0.0

    def joins(pole: Pole, last: Pole) -> bool:
        return (abs(pole.frequency_hz / last.frequency_hz - 1) < frequency_tolerance
                and abs(pole.damping_ratio - last.damping_ratio)
                <= max(damping_tolerance * abs(last.damping_ratio), resolution(last), narrow(last))
                and mac(pole.shape, last.shape) > mac_threshold)

    clusters: list[list[tuple[int, Pole]]] = []
    for n, found in zip(orders, poles):
        # each cluster takes the nearest pole of this order that joins it, nearest pairs
        # first: a spurious pole that comes first must not take over a true mode's track
        options = sorted((abs(pole.frequency_hz / cluster[-1][1].frequency_hz - 1), c, k)
                         for c, cluster in enumerate(clusters) for k, pole in enumerate(found)
                         if joins(pole, cluster[-1][1]))
        taken_clusters, taken_poles = set(), set()
        for _, c, k in options:
            if c not in taken_clusters and k not in taken_poles:
                clusters[c].append((n, found[k]))
                taken_clusters.add(c)
                taken_poles.add(k)
        clusters += [[(n, pole)] for k, pole in enumerate(found) if k not in taken_poles]
    out = []
    for cluster in clusters:
        seen = tuple(n for n, _ in cluster)
        last = cluster[-1][1]
        span = sum(1 for n in orders if n >= seen[0])
        least = min(MIN_PRESENCE, np.ceil(presence * len(orders)))        # a short diagram asks less
        physical = (len(seen) >= max(least, presence * span) and span >= LONG_LIVED * len(orders)
                    and seen[-1] in orders[-3:]
                    and -resolution(last) < last.damping_ratio < PHYSICAL_DAMPING
                    and band[0] <= last.frequency_hz <= band[1])
        settled = [p for _, p in cluster[len(cluster) // 2:]]       # the upper half of its orders
        spread = (np.std([p.frequency_hz for p in settled]),
                  max(np.std([p.damping_ratio for p in settled]), resolution(last)))
        physical &= _settled([p.frequency_hz for _, p in cluster])[1] <= STEADY
        out.append(StablePole(last.frequency_hz, last.damping_ratio, seen, physical, *map(float, spread),
                              tuple(p.frequency_hz for _, p in cluster)))
    return Stabilization(orders, poles, sorted(out, key=lambda c: c.frequency_hz), projection)

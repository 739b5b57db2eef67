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
   row weighted by 1 / (|H_k| sigma_k) when uncertainties are given.
5. The discrete model is mapped back: A = alpha (A_d - I)(A_d + I)^-1, and so on.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
from threadpoolctl import threadpool_limits

from .errors import IdentificationError

PHYSICAL_DAMPING = 0.2    # damping ratio below which a stable pole can be a mechanical mode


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
        if self.discrete is not None:
            a, b, c, d = self.discrete
            z = np.exp(2j * np.pi * np.asarray(freqs_hz, float) / self.sample_rate)
            lam, v = np.linalg.eig(a)
            cv, vb = c @ v, np.linalg.solve(v, b)
            return (cv[None] / (z[:, None, None] - lam[None, None, :])) @ vb + d[None]
        s = 2j * np.pi * np.asarray(freqs_hz, dtype=float)
        return np.moveaxis(self.statespace().horner(s), -1, 0)

    def statespace(self, inputs=None, outputs=None):
        import control
        return control.ss(self.A, self.B, self.C, self.D, inputs=inputs, outputs=outputs)


def identify(freqs_hz: np.ndarray, response: np.ndarray, order: int, *, block_rows: int | None = None,
             uncertainty: np.ndarray | None = None, stable: bool = False,
             sample_rate: float | None = None, weighting: str = "covariance") -> Identified:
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
    logarithm (poles s = log(z) / T)."""
    h = np.asarray(response, dtype=complex)
    q = block_rows or default_block_rows(order, h.shape[1])
    if q * h.shape[1] <= order:
        raise IdentificationError(f"block_rows = {q} with {h.shape[1]} outputs cannot hold {order} states (need q p > order)")
    _check_support(order, q, len(freqs_hz))
    return Projection.of(freqs_hz, h, q, uncertainty, sample_rate, weighting).model(order, stable=stable)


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
    of every order up to q p, so a stabilization diagram needs only one SVD."""

    z: np.ndarray
    response: np.ndarray
    uncertainty: np.ndarray | None
    alpha: float
    block_rows: int
    left: np.ndarray               # left singular vectors of the projected G
    singular_values: np.ndarray
    sample_rate: float | None = None

    @classmethod
    def of(cls, freqs_hz, h: np.ndarray, q: int, uncertainty=None, sample_rate: float | None = None,
           weighting: str = "covariance") -> "Projection":
        """``weighting``: how the uncertainties weigh the projection: 'scalar' (one
        weight per frequency, the RMS absolute uncertainty over the channels), or
        'covariance' (also the noise covariance of G's rows, McKelvey's weighted
        subspace: the SVD of L^-1 G_perp with L L^T that covariance, each output's
        noise level then counting apart)."""
        w = 2 * np.pi * np.asarray(freqs_hz, dtype=float)
        nf, p, m = h.shape
        if q < 2:
            raise IdentificationError("block_rows must be at least 2")
        alpha = float(np.exp(np.mean(np.log(w[w > 0])))) if np.any(w > 0) else 1.0
        if sample_rate is not None and np.any(w >= np.pi * sample_rate):
            raise IdentificationError(f"frequencies at or above Nyquist ({sample_rate / 2:g} Hz) for sampled data")
        z = np.exp(1j * w / sample_rate) if sample_rate else (alpha + 1j * w) / (alpha - 1j * w)
        weight = _weights(h, uncertainty)                   # one scalar per frequency
        # Data matrices: frequency k contributes columns [z^i H_k] and [z^i I_m], i < q.
        powers = z[None, :] ** np.arange(q)[:, None]        # q x nf
        g = (powers[:, None, :, None] * (weight[:, None, None] * h).transpose(1, 0, 2)[None]).reshape(q * p, nf * m)
        wm = (powers[:, None, :, None] * (weight[:, None, None] * np.eye(m)[None, :, :]).transpose(1, 0, 2)[None]
              ).reshape(q * m, nf * m)
        stacked = np.vstack([np.hstack([wm.real, wm.imag]), np.hstack([g.real, g.imag])])
        # LQ factorization: the G rows' part orthogonal to the W rows is the lower-right block
        r = np.linalg.qr(stacked.T, mode="r").T
        projected = r[q * m:, q * m:]
        if weighting == "covariance" and uncertainty is not None:
            chol = np.linalg.cholesky(_row_covariance(h, uncertainty, weight, powers))
            u, sv, _ = np.linalg.svd(scipy.linalg.solve_triangular(chol, projected, lower=True))
            u = np.linalg.qr(chol @ u)[0]                  # an orthonormal basis of the same ranges
        elif weighting in ("scalar", "covariance"):
            u, sv, _ = np.linalg.svd(projected)
        else:
            raise IdentificationError(f"unknown weighting {weighting!r}: 'scalar' or 'covariance'")
        return cls(z, h, uncertainty, alpha, q, u, sv, sample_rate)

    def model(self, order: int, stable: bool = False) -> Identified:
        p = self.response.shape[1]
        observability = self.left[:, :order]
        c_d = observability[:p]
        a_d = np.linalg.lstsq(observability[:-p], observability[p:], rcond=None)[0]
        if stable:
            a_d = _reflect_unstable(a_d)
        b_d, d_d = _fit_b_d(a_d, c_d, self.z, self.response, self.uncertainty)
        if self.sample_rate:
            a, b, c, d = zoh_continuous(a_d, b_d, c_d, d_d, self.sample_rate)
            return Identified(a, b, c, d, self.singular_values, self.alpha, self.sample_rate,
                              (a_d, b_d, c_d, d_d))
        a, b, c, d = _to_continuous(a_d, b_d, c_d, d_d, self.alpha)
        return Identified(a, b, c, d, self.singular_values, self.alpha)


def _row_covariance(h: np.ndarray, uncertainty: np.ndarray, weight: np.ndarray, powers: np.ndarray) -> np.ndarray:
    """The real part of the noise covariance of G's q p rows (power-major), for
    independent noise of standard deviation |H| sigma on every point, under the scalar
    column weights: row (i, o) and row (i', o) share sum_k w_k^2 v_ko z_k^i conj(z_k^i'),
    different outputs nothing."""
    nf, p, m = h.shape
    q = powers.shape[0]
    with np.errstate(invalid="ignore"):
        var = np.nan_to_num(weight[:, None] ** 2 * np.sum((np.abs(h) * uncertainty) ** 2, axis=2), posinf=0.0)
    per_output = np.einsum("ik,ko,jk->oij", powers, var, powers.conj()).real            # (p, q, q)
    full = np.zeros((q, p, q, p))
    for o in range(p):
        full[:, o, :, o] = per_output[o]
    full = full.reshape(q * p, q * p)
    return full + 1e-12 * np.trace(full) / len(full) * np.eye(len(full))


def _weights(h: np.ndarray, uncertainty: np.ndarray | None) -> np.ndarray:
    if uncertainty is None:
        return np.ones(h.shape[0])
    # absolute uncertainty |H| sigma, one number per frequency: their RMS
    absolute = np.sqrt(np.mean((np.abs(h) * uncertainty) ** 2, axis=(1, 2)))
    return 1.0 / np.maximum(absolute, 1e-300 + 1e-12 * np.max(absolute))


def _fit_b_d(a_d, c_d, z, h, uncertainty):
    nf, p, m = h.shape
    n = a_d.shape[0]
    # rows: H_k[:, j] = C (z_k - A)^-1 b_j + d_j, stacked over k and output, real and imag
    phi = np.empty((nf, p, n + p), complex)
    # C (z - A)^-1 = (C V) diag(1 / (z - lambda)) V^-1, for all frequencies at once
    lam, v = np.linalg.eig(a_d)
    cv, vinv = c_d @ v, np.linalg.inv(v)
    phi[:, :, :n] = ((cv[None, :, :] / (z[:, None, None] - lam[None, None, :])) @ vinv)
    phi[:, :, n:] = np.eye(p)
    rows = np.ones((nf, p, m)) if uncertainty is None else 1.0 / np.maximum(np.abs(h) * uncertainty, 1e-300)
    b_d, d_d = np.empty((n, m)), np.empty((p, m))
    for j in range(m):
        wk = rows[:, :, j].reshape(-1)
        lhs = (phi.reshape(nf * p, n + p)) * wk[:, None]
        rhs = h[:, :, j].reshape(-1) * wk
        sol = np.linalg.lstsq(np.vstack([lhs.real, lhs.imag]), np.concatenate([rhs.real, rhs.imag]), rcond=None)[0]
        b_d[:, j], d_d[:, j] = sol[:n], sol[n:]
    return b_d, d_d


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


def modal_parameters(model: Identified) -> list[Mode]:
    """One mode per complex pole pair (and per real pole), sorted by frequency."""
    lam, v = np.linalg.eig(model.A)
    left = np.linalg.inv(v)
    modes = []
    for k in np.argsort(np.abs(lam)):
        if lam[k].imag < 0:
            continue
        wn = abs(lam[k])
        shape = model.C @ v[:, k]
        norm = np.linalg.norm(shape)
        modes.append(Mode(wn / (2 * np.pi), -lam[k].real / wn if wn > 0 else np.nan,
                          shape / norm if norm > 0 else shape, np.outer(shape, left[k] @ model.B)))
    return modes


@dataclass(frozen=True)
class StablePole:
    """A pole seen across orders: its frequency and damping at the highest order."""

    frequency_hz: float
    damping_ratio: float
    orders: tuple[int, ...]       # the orders at which it appeared
    physical: bool


@dataclass(frozen=True)
class Stabilization:
    """Identified poles against model order, with the physical ones told apart."""

    orders: list[int]
    poles: list[list[Mode]]       # per order
    models: list[Identified]
    clusters: list[StablePole]

    def physical(self) -> list[StablePole]:
        return [c for c in self.clusters if c.physical]

    def model(self, order: int) -> Identified:
        return self.models[self.orders.index(order)]

    def to_dict(self) -> dict:
        return {"orders": list(self.orders),
                "poles": [{"frequency_hz": c.frequency_hz, "damping_ratio": c.damping_ratio,
                           "orders": list(c.orders), "physical": c.physical} for c in self.clusters]}

    def plot(self, path=None, band_hz: tuple[float, float] | None = None):
        """Poles against model order: physical ones (recurring, stable) filled, spurious
        ones as small crosses; the singular values that suggest the order beside them.
        Returns the matplotlib figure; saved to ``path`` when one is given."""
        from matplotlib.figure import Figure
        fig = Figure(figsize=(7.0, 6.4), layout="constrained")
        ax, sv = fig.subplots(2, 1)
        for order, modes in zip(self.orders, self.poles):
            f = np.array([m.frequency_hz for m in modes])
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
        values = self.models[-1].singular_values
        sv.semilogy(np.arange(1, len(values) + 1), values / values[0], ".-", color="tab:blue")
        sv.set_xlabel("singular value index")
        sv.set_ylabel("singular value (relative)")
        sv.grid(True, which="both", alpha=0.3)
        if path is not None:
            fig.savefig(path, dpi=130)
        return fig


def mac(a: np.ndarray, b: np.ndarray) -> float:
    """Modal assurance criterion of two complex shapes: 1 for the same shape."""
    return float(abs(np.vdot(a, b)) ** 2 / (np.vdot(a, a).real * np.vdot(b, b).real))


def stabilization(freqs_hz, response, orders, *, uncertainty=None, frequency_tolerance=0.01,
                  damping_tolerance=0.5, mac_threshold=0.9, presence=0.5,
                  sample_rate: float | None = None, weighting: str = "covariance") -> Stabilization:
    """Identify at each order and cluster the poles: a pole is physical when it is
    in the data's band, stable (positive damping below :data:`PHYSICAL_DAMPING`), recurs within ``frequency_tolerance`` (and
    its damping within ``damping_tolerance``, relative: damping estimates move more
    than frequencies) with a shape of MAC above ``mac_threshold`` in at least
    ``presence`` of the orders; the spurious poles every order also produces do not.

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
    models = [projection.model(n) for n in orders]
    poles = [[md for md in modal_parameters(m) if md.frequency_hz > 0] for m in models]
    clusters: list[list[tuple[int, Mode]]] = []
    for n, modes in zip(orders, poles):
        for md in modes:
            for cluster in clusters:
                last = cluster[-1][1]
                if (cluster[-1][0] != n and abs(md.frequency_hz / last.frequency_hz - 1) < frequency_tolerance
                        and abs(md.damping_ratio - last.damping_ratio) <= damping_tolerance * abs(last.damping_ratio)
                        and mac(md.shape, last.shape) > mac_threshold):
                    cluster.append((n, md))
                    break
            else:
                clusters.append([(n, md)])
    out = []
    for cluster in clusters:
        seen = tuple(n for n, _ in cluster)
        last = cluster[-1][1]
        physical = (len(seen) >= presence * len(orders) and 0 < last.damping_ratio < PHYSICAL_DAMPING
                    and band[0] <= last.frequency_hz <= band[1])
        out.append(StablePole(last.frequency_hz, last.damping_ratio, seen, physical))
    return Stabilization(orders, poles, models, sorted(out, key=lambda c: c.frequency_hz))

"""The elimination LMIs of H-infinity output feedback solved by Riccati equations,
where the plant is regular (D12 of full column rank, D21 of full row rank).

The elimination LMI in R (Gahinet & Apkarian 1994) is, after a Schur complement on
its -gamma I blocks and with the null space of [B2' D12'] written out,

    A_r R + R A_r' + R W_r R + Q_r < 0,            R > 0,

a Riccati inequality (the LMI in S is the same for the dual plant). In X = R^-1 it is
A_r' X + X A_r + X Q_r X + W_r < 0, whose solutions lie above the stabilizing
solution X_inf of the Riccati equation; so the LMIs are feasible at gamma exactly when
both equations have stabilizing solutions X_inf, Y_inf >= 0 with rho(X_inf Y_inf) < 1
(the conditions of Doyle, Glover, Khargonekar & Francis), and gamma's infimum is found
by bisection on them: O(n^3) per step where the SDP in R and S costs O(n^6).

At gamma above the infimum the central controller is built from the same two
equations (:func:`controller_family`, which gives every controller of norm below
gamma), and certified by a Lyapunov matrix for which
the closed loop's bounded-real LMI holds when checked (:func:`bounded_real_certificate`).
Taking R, S from the equations for the explicit LMI controller formula instead does
not work: near the infimum X_inf is near singular (eigenvalues down to 1e-9 on a
random 10-state plant, where the SDP's R^-1 stays above 6e-4), and the formula fails
on 6 of 11 plants for lack of margin.

Measured on the 18 COMPleib plants that are regular, with the bound 0.2 % above the
infimum: 13 are designed and certified here (the central controller at 1.0002 times
the infimum, 0.03-0.15 s; AC14, 40 states, 0.9 s), as are the random plants of
bench_synthesis (10 to 50 states, 0.06-0.7 s) and 19 of the 20 of the tests' 4 to 40
states. HE6's loop (poles from -6477 to -0.0014 1/s) has no Lyapunov matrix that can
be checked in double precision (the one found has a norm of 4e9): 10 of its 40 states
have Hankel singular values below 1e-12 of the largest, and the loop's balanced
minimal part is certified instead (:func:`minimal_part_certificate`). The other 4
(CDP, EB5, EB6, REA4) go to the SDP: the bisection finds no gamma with stabilizing
solutions (not diagnosed further, but for EB5: its conditioned plant has modes
decaying at 1.6e-9 1/s).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
import scipy.optimize as sopt

from .plant import GeneralizedPlant
from .reduce import _psd_factor

REGULAR = 1e-8          # D12, D21 of full rank: smallest over largest singular value above this
BISECTION = 1e-8        # relative width of the final bracket on gamma
AXIS = 1e-13           # Hamiltonian eigenvalues nearer the imaginary axis than this (relative) are on it


@dataclass(frozen=True)
class _RiccatiData:
    """A, Q, W of a Riccati equation A'X + XA + XQX + W = 0: the elimination's R
    inequality A_r R + R A_r' + R W_r R + Q_r < 0 in X = R^-1, or the equations of the
    controller family and of the certificate."""

    a: np.ndarray
    q: np.ndarray
    w: np.ndarray


def regular(p: GeneralizedPlant) -> bool:
    """D12 of full column rank and D21 of full row rank (the Riccati assumptions on D;
    a plant with imaginary-axis zeros fails in the bisection instead)."""
    def full(m):
        if 0 in m.shape:
            return False
        sv = np.linalg.svd(m, compute_uv=False)
        return len(sv) == min(m.shape) and sv[-1] > REGULAR * sv[0]
    return full(p.D12) and p.D12.shape[0] >= p.D12.shape[1] and full(p.D21) and \
        p.D21.shape[1] >= p.D21.shape[0]


def _inequality(a, b1, c1, b2, d12, d11, gamma: float) -> _RiccatiData | None:
    """The R inequality at gamma, or None where its constant block fails (gamma at or
    below the norm of the part of D11 no control reaches)."""
    f = sla.null_space(d12.T)                               # directions no control reaches
    e = -d12 @ np.linalg.solve(d12.T @ d12, b2.T)           # [I; E] spans the rest of null([B2' D12'])
    h22 = -gamma * np.eye(d11.shape[0]) + d11 @ d11.T / gamma
    if f.shape[1] == 0:
        v_inv, g = np.zeros((0, 0)), np.zeros((a.shape[0], 0))
    else:
        v = -f.T @ h22 @ f
        try:
            np.linalg.cholesky(v)
        except np.linalg.LinAlgError:
            return None
        v_inv = np.linalg.inv(v)
        g = (b1 @ d11.T / gamma + e.T @ h22) @ f
    cf = c1.T @ f
    a_r = a + e.T @ c1 + g @ v_inv @ cf.T
    w = cf @ v_inv @ cf.T
    cross = e.T @ d11 @ b1.T / gamma
    q = b1 @ b1.T / gamma + cross + cross.T + e.T @ h22 @ e + g @ v_inv @ g.T
    return _RiccatiData(a_r, _sym(q), _sym(w))


def _inequalities(p: GeneralizedPlant, gamma: float) -> tuple[_RiccatiData, _RiccatiData] | None:
    """The R inequality and the S inequality (the R inequality of the dual plant)."""
    r = _inequality(p.A, p.B1, p.C1, p.B2, p.D12, p.D11, gamma)
    s = _inequality(p.A.T, p.C1.T, p.B1.T, p.C2.T, p.D21.T, p.D11.T, gamma)
    return None if r is None or s is None else (r, s)


def _stabilizing(d: _RiccatiData) -> np.ndarray | None:
    """The stabilizing solution X of A' X + X A + X Q X + W = 0 (A + Q X stable), from
    the stable invariant subspace of its Hamiltonian; None when it has eigenvalues on
    the imaginary axis or the subspace is not a graph."""
    n = d.a.shape[0]
    h = np.block([[d.a, d.q], [-d.w, -d.a.T]])
    scale = np.linalg.norm(h, 1)
    try:
        t, u, k = sla.schur(h, sort=lambda re, im: re < 0)
    except (np.linalg.LinAlgError, ValueError):
        return None         # eigenvalues too close to the axis to be ordered
    ev = np.linalg.eigvals(t)
    if k != n or np.abs(ev.real).min() <= AXIS * scale:
        return None
    u1, u2 = u[:n, :n], u[n:, :n]
    if np.linalg.cond(u1) > 1e12:
        return None
    return _sym(np.linalg.solve(u1.T, u2.T).T)


def _feasible(p: GeneralizedPlant, gamma: float) -> bool:
    eqs = _inequalities(p, gamma)
    if eqs is None:
        return False
    x, y = _stabilizing(eqs[0]), _stabilizing(eqs[1])
    if x is None or y is None:
        return False
    tol = 1e-10 * max(np.linalg.norm(x, 2), np.linalg.norm(y, 2), 1.0)
    if np.linalg.eigvalsh(x).min() < -tol or np.linalg.eigvalsh(y).min() < -tol:
        return False
    return np.abs(np.linalg.eigvals(x @ y)).max() < 1.0


def infimum(p: GeneralizedPlant) -> float | None:
    """gamma's infimum over the elimination LMIs (the best H-infinity norm any
    controller reaches), by bisection to BISECTION relative; None when no gamma up to
    2^80 (from 1, or from twice the norm of D11) has stabilizing solutions (a plant
    outside the Riccati assumptions: the SDP decides)."""
    if not regular(p):
        return None
    hi = max(np.linalg.norm(p.D11, 2), 1e-12) * 2 if np.any(p.D11) else 1.0
    for _ in range(80):
        if _feasible(p, hi):
            break
        hi *= 2.0
    else:
        return None
    lo = 0.0
    for _ in range(80):
        lo = hi / 2
        if not _feasible(p, lo):
            break
        hi = lo
    else:
        return hi
    while hi - lo > BISECTION * hi:
        mid = np.sqrt(lo * hi) if lo > 0 else hi / 2
        if _feasible(p, mid):
            hi = mid
        else:
            lo = mid
    return hi


@dataclass(frozen=True)
class ControllerFamily:
    """Every controller of closed-loop norm below ``gamma``: K = F_l(M, Q) for any
    stable Q with ||Q||_inf < gamma (Zhou, Doyle & Glover 1996, ch. 17), Q = 0 the
    central controller. M's pieces are in the normalized channels (D12 = [0; I],
    D21 = [0, I]); ``to_u`` and ``from_y`` undo the normalization."""

    gamma: float
    a: np.ndarray
    b1: np.ndarray
    b2: np.ndarray
    c1: np.ndarray
    c2: np.ndarray
    d11: np.ndarray
    d12: np.ndarray
    d21: np.ndarray
    to_u: np.ndarray
    from_y: np.ndarray

    def controller(self, youla: np.ndarray | None = None) -> tuple[np.ndarray, ...]:
        """(A_k, B_k, C_k, D_k) for a static Youla parameter (controls x measurements,
        largest singular value below gamma; None: the central controller)."""
        q = np.zeros((self.b2.shape[1], self.c2.shape[0])) if youla is None else youla
        ak = self.a + self.b2 @ q @ self.c2
        bk = self.b1 + self.b2 @ q @ self.d21
        ck = self.c1 + self.d12 @ q @ self.c2
        dk = self.d11 + self.d12 @ q @ self.d21
        return ak, bk @ self.from_y, self.to_u @ ck, self.to_u @ dk @ self.from_y


STABLE_STARTS = 8       # random starts of the search for a stabilizing Youla parameter


def stabilizing_youla(family: ControllerFamily) -> np.ndarray | None:
    """A static Youla parameter Q that makes the controller itself stable, with
    sigma_max(Q) < gamma so that the closed loop keeps its norm below gamma: the
    controller's spectral abscissa, max Re eig(A^ + B^2 Q C^2), minimized by Nelder-Mead
    (it is not smooth; HIFOO minimizes it the same way) over Q = 0.999 gamma
    tanh(|U|) U / |U|, from U = 0 and STABLE_STARTS seeded random starts. None when the
    least abscissa found is not below zero. On the quad's 16-state part
    (quad2005_control) this finds a stable controller at 1.002 times the infimum,
    where the central controller has 6 unstable poles at every gamma up to 2x."""
    nu, ny = family.b2.shape[1], family.c2.shape[0]
    radius = 0.999 * family.gamma

    def youla(x):
        u = x.reshape(nu, ny)
        size = np.linalg.norm(u, 2)
        return u * (radius * np.tanh(size) / size) if size > 0 else u

    def abscissa(x):
        return np.linalg.eigvals(family.a + family.b2 @ youla(x) @ family.c2).real.max()

    rng = np.random.default_rng(0)
    best = None
    for start in range(STABLE_STARTS + 1):
        x0 = np.zeros(nu * ny) if start == 0 else rng.standard_normal(nu * ny)
        found = sopt.minimize(abscissa, x0, method="Nelder-Mead",
                              options=dict(maxiter=500 * nu * ny, xatol=1e-8, fatol=1e-12))
        if best is None or found.fun < best.fun:
            best = found
    return youla(best.x) if best.fun < 0 else None


def controller_family(p: GeneralizedPlant, gamma: float) -> ControllerFamily | None:
    """The controllers of norm below ``gamma`` (above the infimum), for a regular plant
    with D22 = 0, in the general form of Zhou, Doyle & Glover (1996,
    ch. 17: the parametrization of all controllers at Q = 0; D11, D12' C1 and B1 D21'
    need not be zero).

    The plant is first normalized: orthogonal changes of w and z (norms unchanged) and
    scalings of u and y give D12 = [0; I] and D21 = [0, I]. With D1. = [D11 D12],
    D.1 = [D11; D21], R = D1.' D1. - diag(gamma^2 I, 0), R~ = D.1 D.1' - diag(gamma^2 I, 0),
    X_inf and Y_inf are the stabilizing solutions of the two Riccati equations, and with
    F = -R^-1 (D1.' C1 + B' X_inf), L = -(B1 D.1' + Y_inf C') R~^-1, Z = (I - Y_inf X_inf / gamma^2)^-1
    and D11's blocks, the controller is
    D^11 = -D1121 D1111' (gamma^2 I - D1111 D1111')^-1 D1112 - D1122,
    D^12 D^12' = I - D1121 (gamma^2 I - D1111' D1111)^-1 D1121',
    D^21' D^21 = I - D1112' (gamma^2 I - D1111 D1111')^-1 D1112,
    B^2 = Z (B2 + L12) D^12, C^2 = -D^21 (C2 + F12), B^1 = -Z L2 + B^2 D^12^-1 D^11,
    C^1 = F2 + D^11 D^21^-1 C^2, A^ = A + B F + B^1 D^21^-1 C^2; M = [[A^, B^1, B^2],
    [C^1, D^11, D^12], [C^2, D^21, 0]], and the central controller is (A^, B^1, C^1, D^11).

    None when gamma is not above the infimum (a condition fails) or the plant is
    outside the assumptions."""
    if not regular(p) or np.any(p.D22):
        return None
    n, nw, nu, nz, ny = p.sizes
    u12, s12, v12t = np.linalg.svd(p.D12)
    uz = np.hstack([u12[:, nu:], u12[:, :nu]])           # z~ = uz' z: D12 -> [0; I]
    to_u = v12t.T / s12                                  # u = to_u u~
    u21, s21, v21t = np.linalg.svd(p.D21)
    vw = np.hstack([v21t[ny:].T, v21t[:ny].T])           # w = vw w~: D21 -> [0, I]
    from_y = (u21 / s21).T                               # y~ = from_y y
    a, b1, b2 = p.A, p.B1 @ vw, p.B2 @ to_u
    c1, c2, d11 = uz.T @ p.C1, from_y @ p.C2, uz.T @ p.D11 @ vw
    d12 = np.vstack([np.zeros((nz - nu, nu)), np.eye(nu)])
    d21 = np.hstack([np.zeros((ny, nw - ny)), np.eye(ny)])
    g2 = gamma ** 2
    q1, q2 = nz - nu, nw - ny                            # the sizes of z1 and w1
    d1111, d1112, d1121, d1122 = d11[:q1, :q2], d11[:q1, q2:], d11[q1:, :q2], d11[q1:, q2:]
    if max(np.linalg.norm(d11[:q1], 2) if q1 else 0.0, np.linalg.norm(d11[:, :q2], 2) if q2 else 0.0) >= gamma:
        return None
    b, c = np.hstack([b1, b2]), np.vstack([c1, c2])
    d1_, d_1 = np.hstack([d11, d12]), np.vstack([d11, d21])
    r = d1_.T @ d1_ - np.diag(np.r_[np.full(nw, g2), np.zeros(nu)])
    rt = d_1 @ d_1.T - np.diag(np.r_[np.full(nz, g2), np.zeros(ny)])
    ri, rti = np.linalg.inv(r), np.linalg.inv(rt)
    x = _stabilizing(_RiccatiData(a - b @ ri @ d1_.T @ c1, -b @ ri @ b.T,
                                  _sym(c1.T @ c1 - c1.T @ d1_ @ ri @ d1_.T @ c1)))
    y = _stabilizing(_RiccatiData(a.T - c.T @ rti @ d_1 @ b1.T, -c.T @ rti @ c,
                                  _sym(b1 @ b1.T - b1 @ d_1.T @ rti @ d_1 @ b1.T)))
    if x is None or y is None:
        return None
    tol = 1e-10 * max(np.linalg.norm(x, 2), np.linalg.norm(y, 2), 1.0)
    if np.linalg.eigvalsh(x).min() < -tol or np.linalg.eigvalsh(y).min() < -tol or \
            np.abs(np.linalg.eigvals(x @ y)).max() >= g2:
        return None
    f = -ri @ (d1_.T @ c1 + b.T @ x)
    el = -(b1 @ d_1.T + y @ c.T) @ rti
    f12, f2 = f[q2:nw], f[nw:]
    l12, l2 = el[:, q1:nz], el[:, nz:]
    m1 = np.linalg.inv(g2 * np.eye(q1) - d1111 @ d1111.T)
    m2 = np.linalg.inv(g2 * np.eye(q2) - d1111.T @ d1111)
    try:
        dh12 = np.linalg.cholesky(_sym(np.eye(nu) - d1121 @ m2 @ d1121.T))
        dh21 = np.linalg.cholesky(_sym(np.eye(ny) - d1112.T @ m1 @ d1112)).T
    except np.linalg.LinAlgError:
        return None
    dh11 = -d1121 @ d1111.T @ m1 @ d1112 - d1122
    z = np.linalg.inv(np.eye(n) - y @ x / g2)
    bh2 = z @ (b2 + l12) @ dh12
    ch2 = -dh21 @ (c2 + f12)
    bh1 = -z @ l2 + bh2 @ np.linalg.solve(dh12, dh11)
    ch1 = f2 + dh11 @ np.linalg.solve(dh21, ch2)
    ah = a + b @ f + bh1 @ np.linalg.solve(dh21, ch2)
    return ControllerFamily(gamma, ah, bh1, bh2, ch1, ch2, dh11, dh12, dh21, to_u, from_y)


def _sym(m: np.ndarray) -> np.ndarray:
    return 0.5 * (m + m.T)


MARGINS = 10.0 ** -np.arange(2.0, 12.5)   # margins delta tried, relative to |W|, largest first


def bounded_real_lmi(a, b, c, d, lyap: np.ndarray, gamma: float) -> np.ndarray:
    """[[A'P + PA, PB, C'], [B'P, -gamma I, D'], [C, D, -gamma I]] (symmetrized): negative
    definite, with P > 0, exactly when P certifies that the norm of (A, B, C, D) is
    below gamma."""
    nw, nz = b.shape[1], c.shape[0]
    return _sym(np.block([[a.T @ lyap + lyap @ a, lyap @ b, c.T], [b.T @ lyap, -gamma * np.eye(nw), d.T],
                          [c, d, -gamma * np.eye(nz)]]))


def violation(a, b, c, d, lyap: np.ndarray, gamma: float) -> float:
    """How far ``lyap`` is from certifying that the norm of (A, B, C, D) is below gamma:
    the largest eigenvalue of the bounded-real LMI (and of -P), computed here, relative
    to the LMI's norm; below 0 when it certifies. A solver's optimum can sit outside its
    own constraints (an SDP's analysis of the quad's lightly damped loops was outside
    by 1.3e-7), so a bound is a certificate only when this is checked."""
    brl = bounded_real_lmi(a, b, c, d, lyap, gamma)
    worst = max(np.linalg.eigvalsh(brl).max(), -np.linalg.eigvalsh(_sym(lyap)).min())
    return float(worst / np.linalg.norm(brl, 2))


def bounded_real_certificate(a, b, c, d, gamma: float, achieved: float) -> np.ndarray | None:
    """A Lyapunov matrix P > 0 with the bounded-real LMI
    [[A'P + PA, PB, C'], [B'P, -gamma I, D'], [C, D, -gamma I]] < 0, for a stable loop
    whose norm ``achieved`` (computed elsewhere) is below gamma; None when none is
    found (the norm is then not below gamma, or too close to it).

    The LMI's Schur complement on its two -gamma I blocks is the Riccati inequality
    F(P) = A_r'P + P A_r + P Q P + W < 0, taken at the geometric mean of ``achieved``
    and gamma (at gamma itself F is then lower still where B or C reach). Two
    candidates, each checked in the LMI at gamma:

    - the solution of F(P) + delta I = 0 (the inequality with the margin delta
      everywhere), for the largest delta of MARGINS that works, by Newton's method on
      Lyapunov equations (Kleinman; each step a Bartels-Stewart solve on the loop's
      own Schur form, accurate where the Hamiltonian's eigenvalues span too many
      decades to be ordered: the central controller's loop on COMPleib HE6 has poles
      from -6477 to -0.0014 1/s);
    - where a slow mode makes any such delta cost more than the norm's room (HE6):
      P = P0 + eps L from F(P0) = 0 and (A_r + Q P0)' L + L (A_r + Q P0) = -I, whose
      F is -eps I + eps^2 L Q L, a margin along the loop's own modes.

    Measured on random 26-40 state plants (the default tests' to_40_states set): the
    first gives a certificate where the second leaves the LMI at +1e-8 (P0 is near
    singular in 22 of 52 directions, and L Q L bounds eps)."""
    nw = b.shape[1]
    between = float(np.sqrt(achieved * gamma))
    m = between * np.eye(nw) - d.T @ d / between
    try:
        np.linalg.cholesky(m)
    except np.linalg.LinAlgError:
        return None
    mi = np.linalg.inv(m)
    a_r = a + b @ mi @ d.T @ c / between
    q = _sym(b @ mi @ b.T)
    w = _sym(c.T @ c / between + c.T @ d @ mi @ d.T @ c / between ** 2)

    def certifies(pl):
        return np.linalg.eigvalsh(pl).min() > 0 and \
            np.linalg.eigvalsh(bounded_real_lmi(a, b, c, d, pl, gamma)).max() < 0

    eye, size = np.eye(len(a)), max(np.linalg.norm(w, 2), 1e-300)
    for rel in MARGINS:
        pl = _newton_riccati(a_r, q, w + rel * size * eye)
        if pl is not None and certifies(pl):
            return pl
    p0 = _newton_riccati(a_r, q, w)
    if p0 is None:
        return None
    lift = _sym(sla.solve_continuous_lyapunov((a_r + q @ p0).T, -eye))
    if not np.all(np.isfinite(lift)) or np.linalg.eigvalsh(lift).min() <= 0:
        return None
    eps = 0.5 / max(np.linalg.norm(lift @ q @ lift, 2), 1e-300)
    for _ in range(12):
        if certifies(p0 + eps * lift):
            return p0 + eps * lift
        eps /= 10
    return None


MINIMAL = 1e-12     # Hankel singular values below this share of the largest are rounding


@dataclass(frozen=True)
class MinimalCertificate:
    """A bounded-real certificate of a stable loop's balanced minimal part: ``lyap``
    certifies that part's norm below gamma - ``tail`` for the ``order`` balanced states
    kept; the ``dropped`` states' Hankel singular values bound the rest of the norm by
    ``tail`` (twice their sum), so the whole loop's norm is below gamma."""

    lyap: np.ndarray
    order: int
    dropped: int
    tail: float


def minimal_part_certificate(a, b, c, d, gamma: float, achieved: float) -> MinimalCertificate | None:
    """:func:`bounded_real_certificate` on the balanced realization of the stable loop
    (A, B, C, D) without its states of Hankel singular value below MINIMAL of the
    largest, at gamma less twice their sum. A loop with nearly uncontrollable or
    unobservable modes has no Lyapunov matrix that can be checked in double precision
    (COMPleib HE6's central controller: 10 of its 40 states below 1e-12, a Lyapunov
    matrix of norm 4e9), its minimal part does. None when the loop is unstable or no
    certificate is found."""
    if not np.all(np.linalg.eigvals(a).real < 0):
        return None
    try:
        wc = sla.solve_continuous_lyapunov(a, -b @ b.T)
        wo = sla.solve_continuous_lyapunov(a.T, -c.T @ c)
    except (np.linalg.LinAlgError, ValueError):
        return None
    lc, lo = _psd_factor(wc), _psd_factor(wo)
    u, hsv, vt = np.linalg.svd(lo.T @ lc)
    if not len(hsv) or hsv[0] <= 0:
        return None
    r = int(np.sum(hsv > MINIMAL * hsv[0]))
    tail = float(2 * hsv[r:].sum())
    sr = np.sqrt(hsv[:r])
    tr, tri = lc @ vt[:r].T / sr, (u[:, :r] / sr).T @ lo.T
    lyap = bounded_real_certificate(tri @ a @ tr, tri @ b, c @ tr, d, gamma - tail, achieved)
    return None if lyap is None else MinimalCertificate(lyap, r, len(hsv) - r, tail)


NEWTON_STEPS = 60


def _newton_riccati(a: np.ndarray, q: np.ndarray, w: np.ndarray) -> np.ndarray | None:
    """The stabilizing solution of F(P) = A'P + PA + PQP + W = 0 (Q, W >= 0, A stable) by
    Newton's method from P = 0, each step (A + Q P)' dP + dP (A + Q P) = -F(P): in this
    increment form the residual falls to rounding (1e-14 of its terms on COMPleib AC4,
    where solving for P itself stalls at 1e-5). It stops when the step no longer
    shrinks; None when A + Q P turns unstable (no solution: the norm is not below
    gamma) or it has not settled in NEWTON_STEPS."""
    pl, last = np.zeros_like(a), np.inf
    for _ in range(NEWTON_STEPS):
        closed = a + q @ pl
        if np.linalg.eigvals(closed).real.max() >= 0:
            return None
        step = _sym(sla.solve_continuous_lyapunov(closed.T, -_sym(a.T @ pl + pl @ a + pl @ q @ pl + w)))
        if not np.all(np.isfinite(step)):
            return None
        pl = pl + step
        size = np.linalg.norm(step, 1) / max(np.linalg.norm(pl, 1), 1e-300)
        if size <= 1e-14 or (size < 1e-4 and size >= last / 2):
            return pl
        last = size
    return None


def h2_controller(p: GeneralizedPlant) -> tuple[np.ndarray, ...] | None:
    """The H2-optimal controller (A_k, B_k, C_k, D_k = 0) of a regular plant with D11 =
    D22 = 0: the two Riccati equations of LQG with their cross terms (Zhou, Doyle &
    Glover 1996, ch. 14),

        A'X + XA - (X B2 + C1' D12) (D12' D12)^-1 (B2' X + D12' C1) + C1' C1 = 0,
        A Y + Y A' - (Y C2' + B1 D21') (D21 D21')^-1 (C2 Y + D21 B1') + B1 B1' = 0,

    F = -(D12' D12)^-1 (B2' X + D12' C1), L = -(Y C2' + B1 D21') (D21 D21')^-1, and the
    controller x_k' = (A + B2 F + L C2) x_k - L y, u = F x_k. None outside the
    assumptions or where an equation has no stabilizing solution."""
    if not regular(p) or np.any(p.D11) or np.any(p.D22):
        return None
    r, rt = p.D12.T @ p.D12, p.D21 @ p.D21.T
    try:
        x = sla.solve_continuous_are(p.A, p.B2, _sym(p.C1.T @ p.C1), r, s=p.C1.T @ p.D12)
        y = sla.solve_continuous_are(p.A.T, p.C2.T, _sym(p.B1 @ p.B1.T), rt, s=p.B1 @ p.D21.T)
    except (np.linalg.LinAlgError, ValueError):
        return None
    f = -np.linalg.solve(r, p.B2.T @ x + p.D12.T @ p.C1)
    el = -np.linalg.solve(rt, p.C2 @ y + p.D21 @ p.B1.T).T
    if not (np.all(np.isfinite(f)) and np.all(np.isfinite(el))):
        return None
    return p.A + p.B2 @ f + el @ p.C2, -el, f, np.zeros((p.B2.shape[1], p.C2.shape[0]))

"""H-infinity and H2 synthesis by linear matrix inequalities (cvxpy with Clarabel).

Methods (the SDPs minimize the objective directly, no bisection):

- :func:`hinf_state_feedback`, :func:`h2_state_feedback`: u = K x from X > 0 and W = K X;
  given several plants they share X (quadratic stability), which makes one gain robust
  for the whole set.
- :func:`hinf_output_feedback`: full-order dynamic output feedback in the *elimination*
  form of Gahinet & Apkarian (1994). Where the plant is regular, its two LMIs are
  solved by their Riccati equations (:mod:`synthesis.riccati`: the infimum by
  bisection, the central controller, a bounded-real certificate checked here; 0.3 s
  at 30 states where the SDP takes 20 s); else, and where that certificate cannot be
  checked (COMPleib HE6), as an SDP: only the two Lyapunov blocks R and S are variables,
  the cheapest form (one SDP takes 43 s at 40 states with Clarabel; larger plants are
  reduced or split by :mod:`synthesis.design`). The controller is recovered afterwards
  from a closed-loop Lyapunov matrix built with well-conditioned factors of I - S R, by
  the explicit formula of Skelton, Iwasaki & Grigoriadis; when the plant leaves too
  little margin for it, the full SGC change of variables is solved instead (its
  centring stepping up to 10 % above the optimum for singular plants, whose infimum
  needs unbounded gains); a plant that defeats this is solved again without Clarabel's
  chordal decomposition, and then regularized.
- :func:`hinf_stable_output_feedback`: the same, for a controller that is stable by
  itself: for a fixed closed-loop Lyapunov matrix, the bounded-real LMI and a
  Lyapunov inequality on the controller's own dynamics, both affine in the controller.
- :func:`h2_output_feedback` and :func:`mixed_output_feedback`: the change of variables
  of Scherer, Gahinet & Chilali (1997) (X, Y, A^, B^, C^, D^), where several objectives
  can share one controller.

One controller for a set of plants is tuned, not solved as an LMI
(:mod:`synthesis.tuning`): the V-K iteration, alternating analysis LMIs and a
controller LMI, stopped at its first controller step on the quad's 5 % OSEM set
(the lightly damped closed loops leave the fixed-Lyapunov step margins of 1e-7).

Every method conditions the plant first (a time scaling that puts the plant's
frequencies near 1 rad/s, and for a single plant a state balancing; the H-infinity norm
does not change, the H2 bound is corrected) and returns a :class:`Design` whose
controller is for the original plant.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import cvxpy as cp
import numpy as np
import scipy.linalg as sla

from . import riccati
from .errors import SynthesisError, SynthesisTimeout
from .plant import GeneralizedPlant, balance_states, check_assumptions, require_stabilizable
from .verify import VERIFY_SLACK, Controller, Verification, verify

SOLVER = dict(solver=cp.CLARABEL, tol_gap_abs=1e-9, tol_gap_rel=1e-9, tol_feas=1e-9,
              tol_infeas_abs=1e-9, tol_infeas_rel=1e-9, max_iter=400,
              direct_solve_method="faer")    # supernodal, multithreaded: 1.2x faster at 30 states
# Clarabel's chordal decomposition splits the coupling LMI [R I; I S] (1.4x faster at 30
# states), but on some singular plants its completed solution is far off (COMPleib TF2:
# an optimum of 735 where every controller achieves 5200): the careful retry goes without.
CAREFUL = dict(chordal_decomposition_enable=False)
STRICT = 1e-7           # margin on strict inequalities, relative to the conditioned plant
RELAX = 2e-3            # the recovered controller's bound may exceed the optimum by this

# each solve is logged at INFO: a long design shows where it is (idwb synthesize prints it)
log = logging.getLogger("synthesis")


@dataclass(frozen=True)
class Design:
    """A synthesized controller with its certificate and its independent verification."""

    controller: Controller
    objective: str
    method: str
    gamma_bound: float            # the LMI certificate of this controller (H-inf, or H2 for 'h2')
    gamma_optimal: float          # the LMI optimum (before recovering a controller)
    verification: list[Verification]
    solve_time_s: float
    notes: list[str] = field(default_factory=list)
    optimum_is: str = "LMI optimum"   # what gamma_optimal is ("tuned to": the tuning's own minimum)

    @property
    def gamma_achieved(self) -> float:
        """The worst achieved closed-loop norm over the plants, recomputed independently."""
        key = "h2" if self.objective in ("h2", "mixed") else "hinf"     # what gamma_bound bounds
        return max(getattr(v, key) for v in self.verification)

    @property
    def stable(self) -> bool:
        return all(v.stable for v in self.verification)

    def to_dict(self) -> dict:
        """Strict JSON: a norm that is infinite is null, with the reason beside it."""
        h2 = max(v.h2 for v in self.verification)
        hinf = max(v.hinf for v in self.verification)
        out = {"objective": self.objective, "method": self.method,
               "gamma_bound": self.gamma_bound, "gamma_optimal": self.gamma_optimal, "optimum_is": self.optimum_is,
               "gamma_achieved": self.gamma_achieved if np.isfinite(self.gamma_achieved) else None,
               "stable": self.stable, "controller_order": self.controller.order,
               "controller_unstable_poles": self.controller.unstable_poles, "solve_time_s": self.solve_time_s,
               "h2_achieved": h2 if np.isfinite(h2) else None,
               "hinf_achieved": hinf if np.isfinite(hinf) else None, "notes": self.notes}
        if not np.isfinite(h2):
            out["h2_achieved_reason"] = ("the closed loop is unstable" if not self.stable else
                                         "infinite: the closed loop feeds disturbances through to the performance "
                                         "outputs directly (D of w -> z is not zero)")
        if not np.isfinite(hinf):
            out["hinf_achieved_reason"] = "the closed loop is unstable"
        return out

    def __str__(self) -> str:
        unstable = self.controller.unstable_poles
        lines = [f"{self.objective} design ({self.method}), controller order {self.controller.order}"
                 + (f", the controller itself has {unstable} unstable pole(s)" if unstable else
                    ", the controller itself is stable"),
                 f"  {self.optimum_is} {self.gamma_optimal:.6g}, certified bound {self.gamma_bound:.6g}, "
                 f"achieved {self.gamma_achieved:.6g}, solved in {self.solve_time_s:.2f} s"]
        lines += [f"  plant {i}: {v}" for i, v in enumerate(self.verification)]
        lines += [f"  note: {n}" for n in self.notes]
        return "\n".join(lines)


# ---------------------------------------------------------------------------------------
# Conditioning: exact, norm-preserving changes of the plant, undone on the controller
@dataclass(frozen=True)
class _Conditioned:
    """The conditioned plant is P(time_scale s_new) with its controls scaled by
    ``control_scale`` (u = diag(control_scale) u_new) and its measurements by
    ``measurement_scale`` (y_new = diag(measurement_scale) y): the H-infinity norm of
    every closed loop is unchanged, the H2 norm divided by sqrt(time_scale)."""

    plant: GeneralizedPlant
    time_scale: float       # s_new = s / time_scale
    control_scale: np.ndarray
    measurement_scale: np.ndarray

    def controller(self, k: Controller, original: GeneralizedPlant) -> Controller:
        """Undo the time scaling, the channel scaling (the state scaling is internal to
        K) and the D22 shift."""
        unscaled = Controller(k.A * self.time_scale, k.B * self.time_scale, k.C, k.D)
        return _undo_d22(_channels_unscaled(unscaled, self.control_scale, self.measurement_scale, original),
                         original.D22)


def _condition(plant: GeneralizedPlant, channels: bool = True) -> _Conditioned:
    su, sy = _channel_scales(plant, channels)
    balanced, _ = balance_states(_channels_scaled(plant, su, sy))
    ev = np.abs(np.linalg.eigvals(balanced.A))
    ev = ev[ev > 0]
    alpha = float(np.exp(np.mean(np.log(ev)))) if len(ev) else 1.0
    alpha = 2.0 ** np.round(np.log2(alpha))
    return _Conditioned(_time_scaled(balanced, alpha), alpha, su, sy)


def _channel_scales(plant: GeneralizedPlant, channels: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Powers of 2 (exact) that give every control's column of [B2; D12] and every
    measurement's row of [C2 D21] a norm near 1 (ones when ``channels`` is False: the
    channels as given). The controller absorbs them, so no closed loop changes; the
    solver sees channels of one size (COMPleib AC18 mixes measurements of 1e-2 and 5e4,
    and Clarabel failed on it until they were scaled)."""
    if not channels:
        return np.ones(plant.sizes[2]), np.ones(plant.sizes[4])

    def unit(norms):
        norms = np.where(norms > 0, norms, 1.0)
        return 2.0 ** np.round(-np.log2(norms))
    return (unit(np.linalg.norm(np.vstack([plant.B2, plant.D12]), axis=0)),
            unit(np.linalg.norm(np.hstack([plant.C2, plant.D21]), axis=1)))


def _channels_scaled(p: GeneralizedPlant, su: np.ndarray, sy: np.ndarray) -> GeneralizedPlant:
    """The plant seen through u = diag(su) u_new and y_new = diag(sy) y."""
    return p._replace(B2=p.B2 * su, D12=p.D12 * su, C2=sy[:, None] * p.C2,
                      D21=sy[:, None] * p.D21, D22=sy[:, None] * p.D22 * su)


def _channels_unscaled(k: Controller, su: np.ndarray, sy: np.ndarray, original: GeneralizedPlant) -> Controller:
    """The controller of the channel-scaled plant, for the original channels."""
    return Controller(k.A, k.B * sy, su[:, None] * k.C, su[:, None] * k.D * sy,
                      original.measurements, original.controls)


def _time_scaled(p: GeneralizedPlant, alpha: float) -> GeneralizedPlant:
    """P(alpha s) with D22 set to zero (the controller's D22 shift is undone afterwards):
    A / alpha, B / alpha, C unchanged."""
    return p._replace(A=p.A / alpha, B1=p.B1 / alpha, B2=p.B2 / alpha, D22=np.zeros_like(p.D22))


def _undo_d22(k: Controller, d22: np.ndarray) -> Controller:
    """A controller designed for D22 = 0 gives u = K y0 with y0 = y - D22 u; for the real
    plant that is K (I + D22 K)^-1 (the loop-shifting transformation)."""
    if not np.any(d22):
        return k
    m = np.linalg.inv(np.eye(d22.shape[0]) + d22 @ k.D)
    return Controller(k.A - k.B @ d22 @ m @ k.C, k.B @ m,
                      k.C - k.D @ d22 @ m @ k.C, k.D @ m, k.inputs, k.outputs)


def _solve(problem: cp.Problem, what: str, plant: GeneralizedPlant, accuracy: float = 1e-9,
           careful: bool = False, deadline: float | None = None) -> None:
    """Solve with Clarabel; ``deadline`` (a time.perf_counter() instant) bounds the solve."""
    settings = {k: (accuracy if k.startswith("tol") else v) for k, v in SOLVER.items()}
    settings.update(CAREFUL if careful else {})
    t0 = time.perf_counter()
    if deadline is not None:
        if deadline <= t0:
            raise SynthesisTimeout(f"{plant.name}: {what}: not started, the time limit is reached")
        settings["time_limit"] = deadline - t0
    try:
        problem.solve(**settings)
    except cp.error.SolverError as err:
        if deadline is not None and time.perf_counter() >= deadline:
            raise SynthesisTimeout(f"{plant.name}: {what}: stopped at the time limit") from err
        raise SynthesisError(f"{plant.name}: {what}: the solver failed ({err})") from err
    log.info("%s: %s: %s in %.1f s", plant.name, what, problem.status, time.perf_counter() - t0)
    if problem.status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
        return
    if problem.status == cp.USER_LIMIT and deadline is not None and time.perf_counter() >= deadline:
        raise SynthesisTimeout(f"{plant.name}: {what}: stopped at the time limit")
    failing = check_assumptions(plant).failing("all")
    reason = "; ".join(str(a) for a in failing) if failing else \
        "no assumption fails: the specification cannot be met (relax the bound or the weights)"
    raise SynthesisError(f"{plant.name}: {what} is {problem.status}: {reason}")


def _sym(m):
    return 0.5 * (m + m.T)


def _null(m: np.ndarray) -> np.ndarray:
    """Orthonormal basis of the null space of m (columns)."""
    if m.shape[0] == 0:
        return np.eye(m.shape[1])
    return sla.null_space(m, rcond=1e-10)


def _pinned(a: Sequence[GeneralizedPlant]) -> list[GeneralizedPlant]:
    plants = list(a) if isinstance(a, (list, tuple)) else [a]
    n0 = plants[0].sizes
    for p in plants[1:]:
        if p.sizes != n0:
            raise SynthesisError(f"{p.name} has sizes {p.sizes}, {plants[0].name} has {n0}: "
                                 "a robust design needs plants of one shape")
    return plants


# ---------------------------------------------------------------------------------------
# State feedback
def _state_feedback(plants, objective: str) -> Design:
    plants = _pinned(plants)
    t0 = time.perf_counter()
    # one common state basis is needed for a common X: time-scale by the first plant only
    alpha = _condition(plants[0]).time_scale
    scaled = [_time_scaled(p, alpha) for p in plants]
    n, nw, nu, nz, ny = scaled[0].sizes
    x = cp.Variable((n, n), symmetric=True)
    w = cp.Variable((nu, n))
    cons = [x >> STRICT * np.eye(n)]
    if objective == "hinf":
        g = cp.Variable()
        for p in scaled:
            m = cp.bmat([[p.A @ x + p.B2 @ w + (p.A @ x + p.B2 @ w).T, p.B1, (p.C1 @ x + p.D12 @ w).T],
                         [p.B1.T, -g * np.eye(nw), p.D11.T],
                         [p.C1 @ x + p.D12 @ w, p.D11, -g * np.eye(nz)]])
            cons.append(_sym(m) << -STRICT * np.eye(n + nw + nz))
        _solve(cp.Problem(cp.Minimize(g), cons), "H-infinity state feedback", plants[0])
    else:
        if any(np.any(p.D11) for p in scaled):
            raise SynthesisError(f"{plants[0].name}: H2 needs D11 = 0 (a direct feedthrough "
                                 "from w to z has infinite H2 norm)")
        zv = cp.Variable((nz, nz), symmetric=True)
        g2 = cp.Variable()
        for p in scaled:
            ax = p.A @ x + p.B2 @ w
            cons.append(_sym(ax + ax.T + p.B1 @ p.B1.T) << -STRICT * np.eye(n))
            cons.append(_sym(cp.bmat([[zv, p.C1 @ x + p.D12 @ w], [(p.C1 @ x + p.D12 @ w).T, x]])) >> 0)
        cons.append(cp.trace(zv) <= g2)
        _solve(cp.Problem(cp.Minimize(g2), cons), "H2 state feedback", plants[0])
    kx = w.value @ np.linalg.inv(x.value)
    # u = K x: a static controller reading the state (the measurement is x itself)
    k = Controller(np.zeros((0, 0)), np.zeros((0, n)), np.zeros((nu, 0)), kx,
                   tuple(f"x{i}" for i in range(n)), plants[0].controls)
    # the H2 norm, unlike the H-infinity norm, scales with time: ||G(alpha s)||_2 = ||G||_2 / sqrt(alpha)
    bound = float(g.value) if objective == "hinf" else float(np.sqrt(g2.value * alpha))
    full_state = [p._replace(C2=np.eye(n), D21=np.zeros((n, nw)), D22=np.zeros((n, nu)),
                             measurements=k.inputs) for p in plants]
    ver = [verify(p, k) for p in full_state]
    return Design(k, objective, f"state feedback LMI ({len(plants)} plant{'s' * (len(plants) > 1)})",
                  bound, bound, ver, time.perf_counter() - t0)


def hinf_state_feedback(plants: GeneralizedPlant | Sequence[GeneralizedPlant]) -> Design:
    """u = K x minimizing the H-infinity norm from w to z (worst case over the plants)."""
    return _state_feedback(plants, "hinf")


def h2_state_feedback(plants: GeneralizedPlant | Sequence[GeneralizedPlant]) -> Design:
    """u = K x minimizing the H2 norm from w to z (worst case over the plants)."""
    return _state_feedback(plants, "h2")


# ---------------------------------------------------------------------------------------
# H-infinity output feedback, elimination form
def _elimination_lmis(p: GeneralizedPlant, r, s, g, margin=STRICT):
    n, nw, nu, nz, ny = p.sizes
    nr = _null(np.hstack([p.B2.T, p.D12.T]))
    ns = _null(np.hstack([p.C2, p.D21]))
    cons = []
    if nr.shape[1]:
        big_r = cp.bmat([[p.A @ r + r @ p.A.T, r @ p.C1.T], [p.C1 @ r, -g * np.eye(nz)]])
        top = nr.T @ big_r @ nr
        side = nr.T @ np.vstack([p.B1, p.D11])
        m = cp.bmat([[top, side], [side.T, -g * np.eye(nw)]])
        cons.append(_sym(m) << -margin * np.eye(m.shape[0]))
    if ns.shape[1]:
        big_s = cp.bmat([[p.A.T @ s + s @ p.A, s @ p.B1], [p.B1.T @ s, -g * np.eye(nw)]])
        top = ns.T @ big_s @ ns
        side = ns.T @ np.vstack([p.C1.T, p.D11.T])
        m = cp.bmat([[top, side], [side.T, -g * np.eye(nz)]])
        cons.append(_sym(m) << -margin * np.eye(m.shape[0]))
    cons.append(_sym(cp.bmat([[r, np.eye(n)], [np.eye(n), s]])) >> margin * np.eye(2 * n))
    return cons


def _contragredient(r: np.ndarray, s: np.ndarray) -> np.ndarray:
    """T with T^-1 R T^-T = T' S T = diag(sigma) (R, S > 0)."""
    lr = np.linalg.cholesky(0.5 * (r + r.T))
    ls = np.linalg.cholesky(0.5 * (s + s.T))
    u, sig, vt = np.linalg.svd(ls.T @ lr)
    return lr @ vt.T / np.sqrt(sig)


def _lyapunov_from(r: np.ndarray, s: np.ndarray) -> np.ndarray:
    """The closed-loop Lyapunov matrix P = [[S, N], [N', *]] with P^-1 = [[R, M], [M', *]],
    from balanced factors N M' = I - S R (SVD: each factor carries sqrt of the singular
    values, so neither is small when the other is large)."""
    n = r.shape[0]
    u, sv, vt = np.linalg.svd(np.eye(n) - s @ r)
    nn, mm = u * np.sqrt(sv), vt.T * np.sqrt(sv)
    pi1 = np.block([[r, np.eye(n)], [mm.T, np.zeros((n, n))]])
    pi2 = np.block([[np.eye(n), s], [np.zeros((n, n)), nn.T]])
    p = np.linalg.solve(pi1.T, pi2.T).T
    return 0.5 * (p + p.T)


def _closed_loop_pieces(p: GeneralizedPlant, nk: int):
    """The closed loop as affine in the controller Omega = [[Ak, Bk], [Ck, Dk]]:
    Acl = A0 + Bb Om Cb, Bcl = B0 + Bb Om D21b, Ccl = C0 + D12b Om Cb, Dcl = D11 + D12b Om D21b."""
    n, nw, nu, nz, ny = p.sizes
    a0 = sla.block_diag(p.A, np.zeros((nk, nk)))
    bb = np.block([[np.zeros((n, nk)), p.B2], [np.eye(nk), np.zeros((nk, nu))]])
    cb = np.block([[np.zeros((nk, n)), np.eye(nk)], [p.C2, np.zeros((ny, nk))]])
    b0 = np.vstack([p.B1, np.zeros((nk, nw))])
    d21b = np.vstack([np.zeros((nk, nw)), p.D21])
    c0 = np.hstack([p.C1, np.zeros((nz, nk))])
    d12b = np.hstack([np.zeros((nz, nk)), p.D12])
    return a0, bb, cb, b0, d21b, c0, d12b


def _bounded_real(p: GeneralizedPlant, lyap: np.ndarray, nk: int, gamma: float):
    """The bounded-real LMI of the closed loop as Theta + Gam Om Lam + (Gam Om Lam)' < 0."""
    n, nw, nu, nz, ny = p.sizes
    a0, bb, cb, b0, d21b, c0, d12b = _closed_loop_pieces(p, nk)
    theta = np.block([[a0.T @ lyap + lyap @ a0, lyap @ b0, c0.T],
                      [b0.T @ lyap, -gamma * np.eye(nw), p.D11.T],
                      [c0, p.D11, -gamma * np.eye(nz)]])
    gam = np.vstack([lyap @ bb, np.zeros((nw, nk + nu)), d12b])
    lam = np.hstack([cb, d21b, np.zeros((nk + ny, nz))])
    return theta, gam, lam


def _controller_explicit(p: GeneralizedPlant, lyap: np.ndarray, nk: int, gamma: float) -> np.ndarray:
    """A controller satisfying the bounded-real LMI for a fixed Lyapunov matrix, from the
    explicit solution of Theta + Gam Om Lam + (.)' < 0 (Skelton, Iwasaki & Grigoriadis
    1998, Thm 2.3.12, with R = I / tau and L = 0):
    Om = -tau Gam' Phi Lam' (Lam Phi Lam')^-1, Phi = (tau Gam Gam' - Theta)^-1 > 0.
    O(n^3), where an LMI in the controller's (n + nu)(n + ny) entries costs minutes.

    It is applied after the congruence diag(P^-1, I, I), which turns the two solvability
    conditions back into the elimination LMIs in R and S with their own margins (in
    P's coordinates one of them shrinks by the square of P's condition number)."""
    theta0, gam0, lam0 = _bounded_real(p, lyap, nk, gamma)
    t = sla.block_diag(np.linalg.inv(lyap), np.eye(theta0.shape[0] - lyap.shape[0]))
    theta, gam, lam = t @ theta0 @ t, t @ gam0, lam0 @ t
    theta = 0.5 * (theta + theta.T)
    gg = gam @ gam.T
    tau = 1.0 / max(np.linalg.norm(gg, 2), 1e-300)
    found = None
    for _ in range(200):
        try:
            np.linalg.cholesky(tau * gg - theta)
            if found is None:
                found = tau            # the least tau (to a factor 2) with Phi > 0
        except np.linalg.LinAlgError:
            if found is not None:
                break                  # rounding at large tau: stop
        if found is not None:
            phi = np.linalg.inv(tau * gg - theta)
            om = -tau * gam.T @ phi @ lam.T @ np.linalg.inv(lam @ phi @ lam.T)
            # the certificate is the LMI with P itself
            x = gam0 @ om @ lam0
            if np.linalg.eigvalsh(theta0 + x + x.T).max() < 0:
                return om
            if tau > 1e8 * found:
                break
        tau *= 2.0
    raise SynthesisError(f"{p.name}: no controller found for the Lyapunov matrix at gamma "
                         f"{gamma:.6g} (the LMI solution is too inaccurate)")


def _split(om: np.ndarray, nk: int) -> tuple[np.ndarray, ...]:
    return om[:nk, :nk], om[:nk, nk:], om[nk:, :nk], om[nk:, nk:]


def hinf_output_feedback(plant: GeneralizedPlant, *, relax: float = RELAX, regularization: bool = True,
                         deadline: float | None = None, stable_controller: bool = False) -> Design:
    """Full-order H-infinity output feedback, gamma minimized in the elimination form.

    The recovered controller is certified for gamma_bound <= (1 + relax) gamma_optimal
    (up to 10 % above it for singular plants, said in the notes). The plant is solved
    with its channels scaled to unit size, and when that fails or needs a relaxed
    bound, also as given (the scaling helps most plants and hurts some: on COMPleib
    AC18 it is what lets Clarabel solve at all, on WEC2 the unscaled solve is the
    clean one); the better achieved norm is kept. A plant that defeats both is solved
    again without chordal decomposition. When a singular plant still
    defeats the solver (no noise on some measurement, an unpenalized control: the
    infimum needs unbounded gains), it is regularized and the regularization searched
    (:func:`_regularization_search`): the best controller on the original plant is
    returned, against the exact LMI infimum where the solver gives one.

    ``deadline`` (a time.perf_counter() instant) stops the design there: with the
    best verified controller so far if the search has one, else SynthesisTimeout.
    ``stable_controller``: when the design's controller has unstable poles, design
    again for one that has none (:func:`hinf_stable_output_feedback`)."""
    design = _hinf_output_feedback(plant, relax, regularization, deadline)
    if stable_controller and design.controller.unstable_poles:
        return hinf_stable_output_feedback(plant, design, deadline=deadline)
    return design


def _hinf_output_feedback(plant: GeneralizedPlant, relax: float, regularization: bool,
                          deadline: float | None) -> Design:
    require_stabilizable(plant)
    t0 = time.perf_counter()
    # A singular plant first gets a controller in seconds: the Riccati equations of the
    # regularized plant (COMPleib JE1, 30 states, whose SDPs did not finish in 1500 s:
    # 4.27 in 10 s; UWV 9.9e-6 and AC18 5.428 in 2 s, where the SDPs reach 0.0351 and
    # 5.514). The SDPs then give the exact optimum, or a better controller.
    secured = _riccati_regularized(plant, relax) if regularization else None
    first = None
    for careful in (False, True):
        designs = []
        for channels in (True, False):
            try:
                d = _hinf_exact(plant, relax, careful=careful, deadline=deadline, channels=channels,
                                fast=not careful)
            except SynthesisTimeout as err:
                d = _secured_at_the_limit(secured, err, "the exact SDP")
                return dataclasses.replace(d, solve_time_s=time.perf_counter() - t0)
            except (SynthesisError, np.linalg.LinAlgError) as err:
                first = first or err
                continue
            if not channels:
                d.notes.insert(0, "solved with the channels as given")
            designs.append(d)
            if d.gamma_bound <= d.gamma_optimal * (1 + relax) * (1 + 1e-9):
                break                   # a clean solve: the other scaling cannot do better
        if designs:
            d = min(designs, key=lambda x: x.gamma_achieved)
            if careful:
                d.notes.insert(0, f"solved without chordal decomposition (with it: {first})")
            return dataclasses.replace(_better(d, secured), solve_time_s=time.perf_counter() - t0)
    if not regularization:
        raise first
    try:
        d = _better(_regularization_search(plant, relax, first, deadline), secured)
    except SynthesisTimeout as err:
        d = _secured_at_the_limit(secured, err, "the regularization search by SDP")
    return dataclasses.replace(d, solve_time_s=time.perf_counter() - t0)


def _secured_at_the_limit(secured: Design | None, stop: SynthesisTimeout, what: str) -> Design:
    """The controller secured before the SDPs, when ``what`` stopped at the time limit."""
    if secured is None:
        raise stop
    secured.notes.append(f"{what} did not finish in the time limit ({stop}): its optimum, and so this "
                         "controller's gap to it, is not known")
    return secured


def _better(d: Design, secured: Design | None) -> Design:
    """The SDP's design, or the one secured before it where that achieves less."""
    if secured is None or secured.gamma_achieved >= d.gamma_achieved:
        return d
    secured.notes.append(f"the SDP's design achieves {d.gamma_achieved:.6g} against an optimum of "
                         f"{d.gamma_optimal:.6g}, above this controller's norm: the solver does not resolve this "
                         "singular plant's infimum")
    return secured


def _riccati_regularized(plant: GeneralizedPlant, relax: float) -> Design | None:
    """For a singular plant (D12 or D21 not of full rank): the best controller on the
    original plant among the central controllers of the regularized plants
    (:func:`_regularized`, channels of unit size, eps down REGULARIZATION) by their
    Riccati equations alone, no SDP: seconds where the SDP takes minutes. The search
    stops when the equations fail twice or the achieved norm has not improved by 1 %
    twice. None for a regular plant, or where no eps gives a verified controller."""
    if riccati.regular(_condition(plant).plant):
        return None
    su, sy, unit, scale = _unit_channels(plant, True)
    best, failed, stalled = None, 0, 0
    for eps in REGULARIZATION:
        d = _hinf_riccati(_regularized(unit, eps * scale, False), relax, True, None)
        if d is None:
            failed += best is not None
        else:
            k = _channels_unscaled(d.controller, su, sy, plant)
            check = verify(plant, k)
            if check.stable and (best is None or check.hinf < best[1].hinf * (1 - 1e-2)):
                best, stalled = (d, check, k, eps), 0
            else:
                stalled += 1
        if failed >= 2 or stalled >= 2:
            break
    if best is None:
        return None
    d, check, k, eps = best
    return Design(k, "hinf", "output feedback, Riccati equations of the regularized plant", d.gamma_bound,
                  d.gamma_optimal, [check], d.solve_time_s,
                  [f"regularized by eps = {eps:.3g} of the plant's scale on the measurements and controls "
                   f"(channels of unit size), achieving {check.hinf:.6g} on the original plant; its certified "
                   f"bound {d.gamma_bound:.6g} is the regularized plant's"])


# the regularization sizes tried, relative to the plant's scale, largest first
REGULARIZATION = 10.0 ** -np.arange(2.0, 10.01, 0.5)


def _unit_channels(plant: GeneralizedPlant, channels: bool):
    """(control scales, measurement scales, the plant with them applied, its scale):
    the scale the regularization sizes are relative to."""
    su, sy = _channel_scales(plant, channels)
    unit = _channels_scaled(plant, su, sy)
    scale = max(np.linalg.norm(np.hstack([unit.C1, unit.D12]), 2),
                np.linalg.norm(np.vstack([unit.B1, unit.D21]), 2), 1e-300)
    return su, sy, unit, scale


def _regularization_search(plant: GeneralizedPlant, relax: float, first: Exception,
                           deadline: float | None) -> Design:
    """The regularized design (eps of noise on every measurement and of penalty on every
    control, with channels of unit size; then also on every state) whose controller
    does best on the original plant, eps searched downwards over REGULARIZATION.

    Each regularized closed loop contains the original one, so each controller's
    bound holds for the original plant; a smaller eps approaches the infimum but is
    numerically harder, and the solver fails or the achieved norm rises below some
    size that depends on the plant. So the search goes down until the achieved norm
    (verified on the original plant) is within the relaxation of the exact infimum,
    or has not improved by 1 % twice running. Taking the first eps the solver got
    through instead left UWV at 0.70 where 2.8e-5 is reachable. When the best is not
    within 10 % of the infimum, the search is repeated with the channels as given
    (COMPleib NN11: 0.0658 with unit channels, 0.0466 as given) and the better kept."""
    infimum = _elimination_optimum(plant, deadline)
    best, tried, solved, timed_out = None, 0, 0, None
    for channels in (True, False):
        su, sy, unit, scale = _unit_channels(plant, channels)
        found = None
        for states in (False, True):
            stalled = 0
            for eps in scale * REGULARIZATION:
                tried += 1
                try:
                    d = _hinf_exact(_regularized(unit, eps, states), relax, careful=True, deadline=deadline,
                                    channels=channels)
                except SynthesisTimeout as err:
                    timed_out = err
                    break
                except (SynthesisError, np.linalg.LinAlgError):
                    stalled += found is not None
                else:
                    k = _channels_unscaled(d.controller, su, sy, plant)     # its D22 shift is done
                    check = verify(plant, k)
                    if check.stable and check.hinf <= d.gamma_bound * (1 + VERIFY_SLACK):
                        solved += 1
                        if found is None or check.hinf < found[2].hinf * (1 - 1e-2):
                            found, stalled = (d, k, check, eps / scale, states, channels), 0
                        else:
                            stalled += 1
                if found is not None and (stalled >= 2 or
                                          (infimum is not None and found[2].hinf <= infimum * (1 + relax))):
                    break
            if found is not None or timed_out:
                break
        if found is not None and (best is None or found[2].hinf < best[2].hinf):
            best = found
        if timed_out or (best is not None and infimum is not None and best[2].hinf <= 1.1 * infimum):
            break
    if best is None:
        raise timed_out or first
    d, k, check, eps, states, channels = best
    if infimum is None:
        against = "the exact LMI gives no infimum (the solver fails on it)"
    elif check.hinf >= infimum:
        against = f"the exact LMI infimum is {infimum:.6g} ({check.hinf / infimum:.4g} times it)"
    else:
        against = (f"the exact LMI's optimum, {infimum:.6g}, is above it: the solver does not "
                   "resolve the infimum at this size")
    return Design(k, "hinf", d.method + ", regularized", d.gamma_bound,
                  infimum if infimum else d.gamma_optimal, [check], 0.0,
                  [f"regularized: the best of {solved} solved of {tried} tried is eps = {eps:.3g} "
                   f"of the plant's scale on the measurements and controls" + " and the states" * states
                   + (" (channels of unit size)" if channels else " (channels as given)")
                   + f", achieving {check.hinf:.6g} on the original plant; {against}; "
                   f"its certified bound {d.gamma_bound:.6g} is the regularized plant's "
                   f"(the exact problem: {first})"
                   + (f"; the search stopped at the time limit ({timed_out})" if timed_out else "")])


def _elimination_optimum(plant: GeneralizedPlant, deadline: float | None) -> float | None:
    """The elimination LMI's optimum of the plant itself (the infimum over all
    controllers), or None when the solver fails on it."""
    try:
        return _elimination(plant, True, deadline)[1]
    except SynthesisTimeout:
        raise
    except SynthesisError:
        return None


def _elimination(plant: GeneralizedPlant, careful: bool, deadline: float | None, channels: bool = True):
    """The conditioned plant, gamma's optimum and the optimal R, S of the elimination LMIs."""
    cond = _condition(plant, channels)
    n = cond.plant.A.shape[0]
    r, s = cp.Variable((n, n), symmetric=True), cp.Variable((n, n), symmetric=True)
    g = cp.Variable()
    _solve(cp.Problem(cp.Minimize(g), _elimination_lmis(cond.plant, r, s, g)),
           "H-infinity output feedback (elimination)", plant, careful=careful, deadline=deadline)
    return cond, float(g.value), r.value, s.value


def _regularized(p: GeneralizedPlant, eps: float, states: bool) -> GeneralizedPlant:
    """The plant with eps of noise on every measurement and eps of penalty on every
    control (D12, D21 of full rank), and with ``states`` also on every state (no
    imaginary-axis zeros left either); its closed loop holds the original one as a
    sub-block, so its norm bounds the original's."""
    n, nw, nu, nz, ny = p.sizes
    k = n if states else 0
    z = np.zeros
    b1 = np.hstack([p.B1, z((n, ny)), eps * np.eye(n, k)])
    d21 = np.hstack([p.D21, eps * np.eye(ny), z((ny, k))])
    c1 = np.vstack([p.C1, z((nu, n)), eps * np.eye(k, n)])
    d12 = np.vstack([p.D12, eps * np.eye(nu), z((k, nu))])
    d11 = np.zeros((nz + nu + k, nw + ny + k))
    d11[:nz, :nw] = p.D11
    return GeneralizedPlant(p.A, b1, p.B2, c1, p.C2, d11, d12, d21, p.D22,
                            p.disturbances + tuple(f"eps_y{i}" for i in range(ny)) + tuple(f"eps_x{i}" for i in range(k)),
                            p.controls,
                            p.performance + tuple(f"eps_u{i}" for i in range(nu)) + tuple(f"eps_x{i}" for i in range(k)),
                            p.measurements, name=f"{p.name}_regularized")


def _hinf_riccati(plant: GeneralizedPlant, relax: float, channels: bool, deadline: float | None) -> Design | None:
    """Where the plant is regular (D12, D21 of full rank): gamma's infimum by bisection
    on the two Riccati equations of the elimination LMIs (:mod:`synthesis.riccati`,
    O(n^3) per step, where one SDP costs 20 s at 30 states), the central controller
    just above it, and its certificate: a Lyapunov matrix for which the bounded-real
    LMI at (1 + relax) times the infimum holds, checked here, or where the loop has
    nearly uncontrollable modes that make it unverifiable in double precision (COMPleib
    HE6), one of the loop's balanced minimal part. None where any step fails
    (imaginary-axis modes, EB5): the SDP decides."""
    t0 = time.perf_counter()
    cond = _condition(plant, channels)
    if not riccati.regular(cond.plant):
        return None
    if deadline is not None and t0 >= deadline:
        raise SynthesisTimeout(f"{plant.name}: H-infinity output feedback (Riccati equations): not started, "
                               "the time limit is reached")
    g_opt = riccati.infimum(cond.plant)
    if g_opt is None:
        return None
    g_bound = g_opt * (1 + relax)
    # the central controller's norm is the gamma it is built for; nearer the infimum its
    # gains grow and the certificate's margin shrinks
    for above in (relax / 10, relax / 2):
        family = riccati.controller_family(cond.plant, g_opt * (1 + above))
        if family is None:
            return None
        scaled = Controller(*family.controller())
        k = cond.controller(scaled, plant)
        check = verify(plant, k)                              # the conditioning keeps the norm
        if not (check.stable and check.hinf < g_bound):
            continue
        loop = _closed_loop_matrices(cond.plant, scaled)
        certificate = "a bounded-real Lyapunov matrix (checked)"
        if riccati.bounded_real_certificate(*loop, g_bound, check.hinf) is None:
            minimal = riccati.minimal_part_certificate(*loop, g_bound, check.hinf)
            if minimal is None:
                continue
            certificate = (f"a bounded-real Lyapunov matrix of the loop's balanced minimal part (checked; "
                           f"{minimal.order} states kept, the {minimal.dropped} dropped bound the rest of the "
                           f"norm by {minimal.tail:.2g})")
        log.info("%s: H-infinity output feedback (Riccati equations of the elimination LMIs) in %.1f s",
                 plant.name, time.perf_counter() - t0)
        notes = [f"the LMIs' infimum by bisection on their Riccati equations; the central "
                 f"controller at {1 + above:.6g} times it, certified at the bound by {certificate}"]
        if check.hinf < g_opt:
            # near-axis Hamiltonian eigenvalues blur the bisection's feasibility test
            # (COMPleib AC14: 4e-7)
            notes.append(f"the bisection's infimum, {g_opt:.8g}, is above this controller's norm: "
                         "the infimum is given as the norm")
            g_opt = check.hinf
        return Design(k, "hinf", "output feedback, elimination LMIs by their Riccati equations",
                      g_bound, g_opt, [check], time.perf_counter() - t0,
                      notes + ([] if channels else ["solved with the channels as given"]))
    return None


def _hinf_exact(plant: GeneralizedPlant, relax: float, careful: bool = False,
                deadline: float | None = None, channels: bool = True, fast: bool = True) -> Design:
    """H-infinity output feedback of one conditioning (``channels``): by the Riccati
    equations where they apply and ``fast``, else by the elimination SDP."""
    if fast:
        design = _hinf_riccati(plant, relax, channels, deadline)
        if design is not None:
            return design
    t0 = time.perf_counter()
    cond, g_opt, r_opt, s_opt = _elimination(plant, careful, deadline, channels)
    n = r_opt.shape[0]
    g_bound = g_opt * (1 + relax)
    t = _contragredient(r_opt, s_opt)
    p = cond.plant.similar(t)
    ti = np.linalg.inv(t)
    r_opt, s_opt = ti @ r_opt @ ti.T, t.T @ s_opt @ t
    notes = []
    # First try the optimal R, S themselves (in coordinates where they are equal and
    # diagonal, a contragredient transformation as in balanced truncation): it saves
    # a second SDP whenever their margin suffices for the controller formula.
    try:
        lyap = _lyapunov_from(r_opt, s_opt)
        k = cond.controller(Controller(*_split(_controller_explicit(p, lyap, n, g_bound), n)), plant)
        check = verify(plant, k)
        if check.stable and check.hinf <= g_bound:
            return Design(k, "hinf", "output feedback LMI, elimination form", g_bound, g_opt,
                          [check], time.perf_counter() - t0, ["controller from the optimal R, S"])
        notes.append(f"the optimal R, S gave a controller achieving {check.hinf:.6g}: centred")
    except (SynthesisError, np.linalg.LinAlgError):
        notes.append("the optimal R, S were too close to singular: centred")
    # At the optimum the LMIs are singular: step inside, at half the allowed relaxation,
    # to the R, S with the largest margin on every inequality within a bound on their
    # size. The controller formula needs the margin; bounded R, S bound the gains.
    try:
        r, s = _centred(p, r_opt, s_opt, g_opt * (1 + relax / 2), plant, careful, deadline)
        om = _controller_explicit(p, _lyapunov_from(r, s), n, g_bound)
        k = cond.controller(Controller(*_split(om, n)), plant)
        check = verify(plant, k)
        if not (check.stable and check.hinf <= g_bound * (1 + VERIFY_SLACK)):
            raise SynthesisError(f"the recovered controller achieves {check.hinf:.6g}")
    except (SynthesisError, np.linalg.LinAlgError):
        # Lightly damped plants (suspensions, Q ~ 1000) can leave too little margin for
        # the formula: then the full change of variables (X, Y and the controller's
        # transformed matrices, n^2 more variables) recovers the controller exactly
        notes.append("the elimination form lacked margin: solved in the full change of variables")
        design = _hinf_full(plant, cond, relax, careful, deadline)
        design.notes[:0] = notes
        design = dataclasses.replace(design, solve_time_s=time.perf_counter() - t0)
        if not design.stable:
            raise SynthesisError(f"{plant.name}: the LMI solutions are too inaccurate to give a "
                                 f"stabilizing controller (LMI optimum {g_opt:.6g}; a numerically "
                                 "hard plant: try other weights or a reduced plant)") from None
        if design.gamma_achieved > design.gamma_bound * (1 + VERIFY_SLACK):
            raise SynthesisError(f"{plant.name}: the recovered controller achieves "
                                 f"{design.gamma_achieved:.6g}, above its bound {design.gamma_bound:.6g} "
                                 "(the LMI solution is inaccurate)") from None
        return design
    return Design(k, "hinf", "output feedback LMI, elimination form", g_bound, g_opt,
                  [check], time.perf_counter() - t0, notes)


def _centred(p: GeneralizedPlant, r_opt: np.ndarray, s_opt: np.ndarray, gamma: float, plant: GeneralizedPlant,
             careful: bool, deadline: float | None) -> tuple[np.ndarray, np.ndarray]:
    """The R, S of the elimination LMIs at ``gamma`` (above the optimum) with the
    largest margin on every inequality, within a bound on their size (ten times the
    geometric mean of the optimal ones' norms): the controller formula needs the
    margin, bounded R, S bound the gains."""
    n = p.sizes[0]
    cap = 10 * max(np.linalg.norm(r_opt, 2) * np.linalg.norm(s_opt, 2), 1.0) ** 0.5
    r, s = cp.Variable((n, n), symmetric=True), cp.Variable((n, n), symmetric=True)
    margin = cp.Variable()
    cons = _elimination_lmis(p, r, s, gamma, margin) + [r << cap * np.eye(n), s << cap * np.eye(n)]
    _solve(cp.Problem(cp.Maximize(margin), cons), "H-infinity output feedback (centering)", plant,
           accuracy=1e-7, careful=careful, deadline=deadline)
    return r.value, s.value


# bounds tried for a stable controller, in multiples of the unconstrained design's
STABLE_BOUNDS = (1.0, 1.1, 1.25, 1.5, 2.0, 3.0, 5.0)
CONTROLLER_CAP = 10.0    # the stable controller's entries, at most this times the unconstrained one's


def hinf_stable_output_feedback(plant: GeneralizedPlant, unconstrained: Design, *,
                                deadline: float | None = None) -> Design:
    """An H-infinity output-feedback controller that is stable by itself (it runs open
    loop whenever a loop is switched off or saturates), for a plant whose unconstrained
    design's controller is not.

    Where the plant is regular, first among the controllers of norm below each bound
    (:func:`_stable_riccati`: a static Youla parameter of the central controller that
    makes the controller stable; the quad's 16-state part gets one at the first bound,
    +0.10 % in gamma). Else, or where that finds none:
    with the closed loop's Lyapunov matrix P fixed, the bounded-real LMI is affine in
    the controller, and so is A_k Q + Q A_k' < 0 (Q > 0 the inverse of P's controller
    block), which certifies that the controller's own A_k is stable: one LMI in the
    controller (:func:`_stable_controller_lmi`). P at a bound g is taken two ways: from
    the centred R, S of the elimination LMIs, and as the unconstrained controller's
    closed-loop Lyapunov matrix with the largest margin. g starts at what the
    unconstrained controller achieves and is raised (STABLE_BOUNDS) until one is
    feasible; the cost in gamma is in the notes. A sufficient condition with Q tied to
    P: a stable controller may exist where this finds none, and SynthesisError then
    says what each bound gave. Measured: COMPleib HE2 +38.5 % and HE3 +0.05 % in
    gamma; none found for HE1 and NN3 (singular plants), nor by this LMI for the quad's
    16-state part (its best margin is -0.43 up to 5x; the Youla parameter finds one)."""
    t0 = time.perf_counter()
    design = _stable_riccati(plant, unconstrained, deadline)
    if design is not None:
        return dataclasses.replace(design, solve_time_s=time.perf_counter() - t0)
    cond, _, r_opt, s_opt = _elimination(plant, False, deadline)
    alpha, su, sy, scaled = cond.time_scale, cond.control_scale, cond.measurement_scale, cond.plant
    start = _undo_d22(unconstrained.controller, -plant.D22)         # designed for D22 = 0
    k0 = Controller(start.A / alpha, start.B / (alpha * sy), start.C / su[:, None], start.D / su[:, None] / sy)
    nk = k0.order
    cap = CONTROLLER_CAP * np.abs(np.block([[k0.A, k0.B], [k0.C, k0.D]])).max()

    def centred(g):
        return _lyapunov_from(*_centred(scaled, r_opt, s_opt, g, plant, False, deadline))

    def analysed(g):
        problem, lyap, _ = _analysis(scaled, k0, g)
        _solve(problem, "H-infinity output feedback (stable controller: analysis)", plant, accuracy=1e-7,
               careful=True, deadline=deadline)
        return lyap.value

    tried = []
    for factor in STABLE_BOUNDS:
        g = unconstrained.gamma_achieved * factor * (1 + RELAX)      # conditioning keeps the norm
        for source, lyapunov in (("centred", centred), ("analysed", analysed)):
            try:
                problem, om, margin = _stable_controller_lmi(scaled, lyapunov(g), nk, g, cap)
                _solve(problem, "H-infinity output feedback (stable controller)", plant, accuracy=1e-7,
                       deadline=deadline)
            except SynthesisTimeout:
                raise
            except (SynthesisError, np.linalg.LinAlgError) as err:
                tried.append(f"{factor:g}x {source}: {err}")
                continue
            if not margin.value > 0:
                tried.append(f"{factor:g}x {source}: infeasible (margin {margin.value:.2g})")
                continue
            k = cond.controller(Controller(*_split(om.value, nk)), plant)
            check = verify(plant, k)
            if check.stable and k.unstable_poles == 0 and check.hinf <= g * (1 + VERIFY_SLACK):
                return Design(k, "hinf", "output feedback LMI, stable controller", g, unconstrained.gamma_optimal,
                              [check], time.perf_counter() - t0, [_stable_cost(check, unconstrained)])
            tried.append(f"{factor:g}x {source}: closed loop {'stable' if check.stable else 'unstable'}, "
                         f"{k.unstable_poles} unstable controller pole(s), achieved {check.hinf:.6g}")
    raise SynthesisError(f"{plant.name}: no stable controller found up to {STABLE_BOUNDS[-1]:g} times the "
                         f"unconstrained controller's {unconstrained.gamma_achieved:.6g} ({'; '.join(tried)})")


def _stable_cost(check: Verification, unconstrained: Design) -> str:
    return (f"a stable controller required: achieved {check.hinf:.6g} against "
            f"{unconstrained.gamma_achieved:.6g} with the unconstrained controller "
            f"({unconstrained.controller.unstable_poles} unstable pole(s)), "
            f"{100 * (check.hinf / unconstrained.gamma_achieved - 1):+.3g} % in gamma")


def _stable_riccati(plant: GeneralizedPlant, unconstrained: Design, deadline: float | None) -> Design | None:
    """A stable controller among the controllers of norm below each bound of
    STABLE_BOUNDS (times the unconstrained design's achieved norm, relaxed): the
    Riccati family at the bound over (1 + RELAX / 2), a static Youla parameter that
    makes its controller stable (:func:`synthesis.riccati.stabilizing_youla`), and
    the certificate at the bound, checked, as for the unconstrained design (the
    quad's part: +0.10 % in gamma, certified 0.1 % above its norm). None where the
    plant is not regular or no bound gives one."""
    cond = _condition(plant)
    if not riccati.regular(cond.plant):
        return None
    for factor in STABLE_BOUNDS:
        if deadline is not None and time.perf_counter() >= deadline:
            raise SynthesisTimeout(f"{plant.name}: H-infinity output feedback (stable controller, Youla "
                                   f"parameter at {factor:g}x): stopped at the time limit")
        g_bound = unconstrained.gamma_achieved * factor * (1 + RELAX)
        family = riccati.controller_family(cond.plant, g_bound / (1 + RELAX / 2))
        youla = None if family is None else riccati.stabilizing_youla(family)
        if youla is None:
            continue
        scaled = Controller(*family.controller(youla))
        k = cond.controller(scaled, plant)
        check = verify(plant, k)                              # the conditioning keeps the norm
        if check.stable and k.unstable_poles == 0 and check.hinf < g_bound and riccati.bounded_real_certificate(
                *_closed_loop_matrices(cond.plant, scaled), g_bound, check.hinf) is not None:
            slowest = -np.linalg.eigvals(k.A).real.max()
            return Design(k, "hinf", "output feedback, elimination LMIs by their Riccati equations, "
                          "stable controller", g_bound, unconstrained.gamma_optimal, [check], 0.0,
                          [_stable_cost(check, unconstrained),
                           f"a static Youla parameter (largest singular value {np.linalg.norm(youla, 2):.4g}, "
                           f"below the family's {family.gamma:.6g}) makes the controller stable (its slowest "
                           f"pole decays at {slowest:.3g} 1/s); certified at the bound by a bounded-real "
                           "Lyapunov matrix (checked)"])
    return None


def _stable_controller_lmi(p: GeneralizedPlant, lyap: np.ndarray, nk: int, gamma: float, cap: float):
    """For a fixed closed-loop Lyapunov matrix P: the controller Omega with the largest
    margin on both the bounded-real LMI at ``gamma`` and A_k Q + Q A_k' < 0 (Q the
    inverse of P's controller block), its entries bounded by ``cap``. Both are taken
    after congruences by P^-1/2 and Q^-1/2: the same LMIs, without the spread of the
    Lyapunov matrices' eigenvalues in their entries (as given, Clarabel fails on the
    quad's 16-state part, P of condition 1.7e7). Minimizing gamma instead leaves the
    solver at a singular boundary; a fixed bound with a margin stays inside."""
    n, nw, nu, nz, ny = p.sizes
    theta, gam, lam = _bounded_real(p, lyap, nk, gamma)
    t = sla.block_diag(_inverse_sqrt(lyap), np.eye(nw + nz))
    theta, gam, lam = _sym(t @ theta @ t), t @ gam, lam @ t
    q = np.linalg.inv(lyap[n:, n:])
    h = _inverse_sqrt(q)
    om = cp.Variable((nk + nu, nk + ny))
    margin = cp.Variable()
    ak = om[:nk, :nk]
    brl = theta + gam @ om @ lam + (gam @ om @ lam).T
    own = h @ (ak @ q + q @ ak.T) @ h
    cons = [_sym(brl) << -margin * np.eye(brl.shape[0]), _sym(own) << -margin * np.eye(nk),
            cp.abs(om) <= cap, margin <= 1.0]
    return cp.Problem(cp.Maximize(margin), cons), om, margin


def _inverse_sqrt(x: np.ndarray) -> np.ndarray:
    """X^-1/2 of a symmetric positive definite X."""
    w, v = np.linalg.eigh(_sym(x))
    if w[0] <= 0:
        raise np.linalg.LinAlgError("the Lyapunov matrix is not positive definite")
    return (v / np.sqrt(w)) @ v.T


def _hinf_full(plant: GeneralizedPlant, cond: _Conditioned, relax: float = RELAX,
               careful: bool = False, deadline: float | None = None) -> Design:
    """H-infinity output feedback in the change of variables of SGC (1997): gamma
    minimized, then the variables re-centred at (1 + relax/2) gamma with the largest
    margin (so the recovered controller's certificate does not rest on the solver's
    last digits). Singular problems (D21 = 0 and the like) attain their infimum only
    with unbounded gains: the centring steps further from it, up to 10 %, until the
    controller is sound."""
    t0 = time.perf_counter()
    p = cond.plant
    n, nw, nu, nz, ny = p.sizes
    v = _sgc_variables(p, strictly_proper=False)
    g = cp.Variable()
    big_x = _sgc_blocks(p, v, [0], [0])[4]
    cons = _sgc_hinf(p, v, list(range(nw)), list(range(nz)), g)
    _solve(cp.Problem(cp.Minimize(g), cons + [_sym(big_x) >> STRICT * np.eye(2 * n)]),
           "H-infinity output feedback (full form)", plant, careful=careful, deadline=deadline)
    g_opt = float(g.value)
    cap = 10 * max(np.linalg.norm(v["X"].value, 2), np.linalg.norm(v["Y"].value, 2), 1.0)
    steps = (relax, 1e-2, 5e-2, 0.2)
    for step in steps:
        g_bound = g_opt * (1 + step / 2)
        margin = cp.Variable()
        cons = _sgc_hinf(p, v, list(range(nw)), list(range(nz)), g_bound, margin)
        cons += [_sym(big_x) >> margin * np.eye(2 * n), v["X"] << cap * np.eye(n),
                 v["Y"] << cap * np.eye(n), margin <= 1.0]
        try:
            _solve(cp.Problem(cp.Maximize(margin), cons), "H-infinity output feedback (full form, centring)",
                   plant, accuracy=1e-7, careful=careful, deadline=deadline)
            k = cond.controller(_sgc_controller(p, v), plant)
        except (SynthesisError, np.linalg.LinAlgError):
            if step == steps[-1]:
                raise
            continue
        check = verify(plant, k)
        if check.stable and check.hinf <= g_bound * (1 + VERIFY_SLACK):
            break
    notes = [f"bound relaxed to {100 * step / 2:g} % above the optimum for a sound controller"] \
        if step != relax else []
    return Design(k, "hinf", "output feedback LMI, SGC change of variables", g_bound, g_opt,
                  [check], time.perf_counter() - t0, notes)


# ---------------------------------------------------------------------------------------
# H2 and mixed H2 / H-infinity output feedback: the change of variables of SGC (1997)
def _sgc_variables(p: GeneralizedPlant, strictly_proper: bool):
    n, nw, nu, nz, ny = p.sizes
    v = dict(X=cp.Variable((n, n), symmetric=True), Y=cp.Variable((n, n), symmetric=True),
             K=cp.Variable((n, n)), L=cp.Variable((n, ny)), M=cp.Variable((nu, n)))
    v["N"] = np.zeros((nu, ny)) if strictly_proper else cp.Variable((nu, ny))
    return v


def _sgc_blocks(p: GeneralizedPlant, v, w_idx, z_idx):
    """The closed loop in the new variables for the channels w_idx -> z_idx."""
    n = p.A.shape[0]
    x, y, k, l, m, nn = v["X"], v["Y"], v["K"], v["L"], v["M"], v["N"]
    b1, c1 = p.B1[:, w_idx], p.C1[z_idx]
    d11, d12, d21 = p.D11[np.ix_(z_idx, w_idx)], p.D12[z_idx], p.D21[:, w_idx]
    big_a = cp.bmat([[p.A @ x + p.B2 @ m, p.A + p.B2 @ nn @ p.C2], [k, y @ p.A + l @ p.C2]])
    big_b = cp.bmat([[b1 + p.B2 @ nn @ d21], [y @ b1 + l @ d21]])
    big_c = cp.bmat([[c1 @ x + d12 @ m, c1 + d12 @ nn @ p.C2]])
    big_d = d11 + d12 @ nn @ d21
    big_x = cp.bmat([[x, np.eye(n)], [np.eye(n), y]])
    return big_a, big_b, big_c, big_d, big_x


def _sgc_hinf(p, v, w_idx, z_idx, g, margin=STRICT):
    a, b, c, d, _ = _sgc_blocks(p, v, w_idx, z_idx)
    nw, nz = len(w_idx), len(z_idx)
    m = cp.bmat([[a + a.T, b, c.T], [b.T, -g * np.eye(nw), d.T], [c, d, -g * np.eye(nz)]])
    return [_sym(m) << -margin * np.eye(m.shape[0])]


def _sgc_h2(p, v, w_idx, z_idx, nu2):
    a, b, c, d, big_x = _sgc_blocks(p, v, w_idx, z_idx)
    n2, nw, nz = 2 * p.A.shape[0], len(w_idx), len(z_idx)
    wv = cp.Variable((nz, nz), symmetric=True)
    m1 = cp.bmat([[a + a.T, b], [b.T, -np.eye(nw)]])
    m2 = cp.bmat([[big_x, c.T], [c, wv]])
    cons = [_sym(m1) << -STRICT * np.eye(n2 + nw), _sym(m2) >> STRICT * np.eye(n2 + nz),
            cp.trace(wv) <= nu2]
    if not isinstance(d, np.ndarray):
        cons.append(d == 0)
    elif np.any(d):
        raise SynthesisError(f"{p.name}: H2 needs no direct path from w to z (D11 = 0 on the "
                             "H2 channels); weight the performance outputs with a roll-off")
    return cons


def _sgc_controller(p: GeneralizedPlant, v) -> Controller:
    x, y = v["X"].value, v["Y"].value
    k, l, m = v["K"].value, v["L"].value, v["M"].value
    dk = v["N"] if isinstance(v["N"], np.ndarray) else v["N"].value
    n = x.shape[0]
    u_, sv, vt = np.linalg.svd(np.eye(n) - x @ y)        # M N' = I - X Y, balanced factors
    mm, nn = u_ * np.sqrt(sv), vt.T * np.sqrt(sv)
    ck = np.linalg.solve(mm, (m - dk @ p.C2 @ x).T).T
    bk = np.linalg.solve(nn, l - y @ p.B2 @ dk)
    rest = k - nn @ bk @ p.C2 @ x - y @ p.B2 @ ck @ mm.T - y @ (p.A + p.B2 @ dk @ p.C2) @ x
    ak = np.linalg.solve(mm, np.linalg.solve(nn, rest).T).T
    return Controller(ak, bk, ck, dk)


def _channels(plant: GeneralizedPlant, w: Sequence[str] | None, z: Sequence[str] | None):
    def idx(names, pool, what):
        if names is None:
            return list(range(len(pool)))
        missing = [s for s in names if s not in pool]
        if missing:
            raise SynthesisError(f"{plant.name}: no {what} named {', '.join(missing)}; "
                                 f"{what}s: {', '.join(pool)}")
        return [pool.index(s) for s in names]
    return idx(w, list(plant.disturbances), "disturbance"), idx(z, list(plant.performance), "performance output")


def h2_output_feedback(plant: GeneralizedPlant, deadline: float | None = None) -> Design:
    """Full-order H2-optimal output feedback (strictly proper controller)."""
    return mixed_output_feedback(plant, gamma_max=None, deadline=deadline)


def mixed_output_feedback(plant: GeneralizedPlant, *, gamma_max: float | None,
                          h2_channels: tuple[Sequence[str] | None, Sequence[str] | None] = (None, None),
                          hinf_channels: tuple[Sequence[str] | None, Sequence[str] | None] = (None, None),
                          deadline: float | None = None) -> Design:
    """Minimize the H2 norm on ``h2_channels`` (disturbance names, performance names;
    None for all) subject to the H-infinity norm on ``hinf_channels`` staying below
    ``gamma_max`` (no H-infinity constraint when None: plain H2). One Lyapunov matrix
    for both objectives, as SGC (1997) do, so the H2 value is an upper bound.

    On all channels of a regular plant the Riccati equations come first
    (:func:`_mixed_riccati`); the SDP where they do not apply."""
    require_stabilizable(plant)
    t0 = time.perf_counter()
    if h2_channels == (None, None) and hinf_channels == (None, None):
        design = _mixed_riccati(plant, gamma_max)
        if design is not None:
            return design
    cond = _condition(plant)
    p = cond.plant
    v = _sgc_variables(p, strictly_proper=True)
    nu2 = cp.Variable()
    cons = _sgc_h2(p, v, *_channels(p, *h2_channels), nu2)
    if gamma_max is not None:
        cons += _sgc_hinf(p, v, *_channels(p, *hinf_channels), gamma_max)
    what = "H2 output feedback" if gamma_max is None else f"mixed H2 / H-infinity (gamma <= {gamma_max:g})"
    _solve(cp.Problem(cp.Minimize(nu2), cons), what, plant, deadline=deadline)
    k = cond.controller(_sgc_controller(p, v), plant)
    h2 = float(np.sqrt(nu2.value * cond.time_scale))      # H2 scales with time, see above
    design = Design(k, "h2" if gamma_max is None else "mixed", "output feedback LMI, SGC change of variables",
                    h2, h2, [verify(plant, k)], time.perf_counter() - t0)
    if gamma_max is not None:
        design.notes.append(f"H-infinity constraint {gamma_max:g} on {hinf_channels}")
    return design


MIXED_STEPS = 24        # bisection steps on the level of the central H-infinity controller


def _mixed_riccati(plant: GeneralizedPlant, gamma_max: float | None) -> Design | None:
    """H2 and mixed H2 / H-infinity by Riccati equations, for a regular plant with no
    direct path from w to z (D11 = 0), on all its channels; None otherwise, or where an
    equation fails (the SDP decides then).

    H2: the LQG controller (:func:`synthesis.riccati.h2_controller`) is the optimum, its
    norm computed from the closed loop's own Lyapunov equation. Mixed: that controller
    where it meets the H-infinity bound (then it solves the mixed problem exactly);
    else the central H-infinity controllers of the Riccati family, which tend to it as
    their level grows: the highest level whose closed loop stays within ``gamma_max``,
    found by bisection between ``gamma_max`` (whose central controller is below it) and
    a level whose controller is not. Its H2 norm is not proved optimal (the H2 optimum
    is given beside it as a lower bound); its H-infinity norm is certified by a
    bounded-real Lyapunov matrix checked here (SGC's LMI with one Lyapunov matrix for
    both failed in Clarabel on the quad's lightly damped plant)."""
    t0 = time.perf_counter()
    cond = _condition(plant)
    p = cond.plant
    if np.any(p.D11):
        return None
    pieces = riccati.h2_controller(p)
    if pieces is None:
        return None
    k2 = cond.controller(Controller(*pieces), plant)
    h2_check = verify(plant, k2)
    if not h2_check.stable:
        return None
    h2_opt = h2_check.h2
    method = "output feedback, Riccati equations"
    if gamma_max is None:
        return Design(k2, "h2", method + " of H2 (LQG)", h2_opt, h2_opt, [h2_check], time.perf_counter() - t0,
                      ["the H2 optimum: the LQG controller of the two Riccati equations, its norm from the "
                       "closed loop's Lyapunov equation"])
    if h2_check.hinf <= gamma_max:
        return Design(k2, "mixed", method + " of H2 (LQG)", h2_opt, h2_opt, [h2_check], time.perf_counter() - t0,
                      [f"the H2-optimal controller meets the H-infinity bound {gamma_max:g} (its norm "
                       f"{h2_check.hinf:.6g}): it solves the mixed problem"])

    def central(level):
        """(level, scaled controller, controller, its check) where it keeps the bound, else None."""
        family = riccati.controller_family(p, level)
        if family is None:
            return None
        scaled = Controller(*family.controller())
        k = cond.controller(scaled, plant)
        check = verify(plant, k)
        return (level, scaled, k, check) if check.stable and check.hinf <= gamma_max else None

    lo, hi = gamma_max, 2 * gamma_max
    best = central(lo)
    if best is None:
        return None                         # gamma_max at or below the infimum: infeasible here
    for _ in range(MIXED_STEPS):            # a level whose controller breaks the bound
        trial = central(hi)
        if trial is None:
            break
        best, lo, hi = trial, hi, 2 * hi
    for _ in range(MIXED_STEPS):
        mid = np.sqrt(lo * hi)
        trial = central(mid)
        if trial is None:
            hi = mid
        else:
            best, lo = min(best, trial, key=lambda t: t[3].h2), mid
        if hi / lo - 1 < 1e-4:
            break
    level, scaled, k, check = best
    notes = [f"the central H-infinity controller at level {level:.6g} (the highest within the bound "
             f"{gamma_max:g}, by bisection): H2 {check.h2:.6g} against the unconstrained H2 optimum "
             f"{h2_opt:.6g}, which breaks the bound (H-infinity {h2_check.hinf:.6g})"]
    certified = riccati.bounded_real_certificate(*_closed_loop_matrices(p, scaled), gamma_max, check.hinf)
    notes.append(f"H-infinity {check.hinf:.6g} " + ("certified below the bound by a bounded-real Lyapunov matrix "
                                                      "(checked)" if certified is not None else
                                                      "computed by the Hamiltonian method; no Lyapunov "
                                                      "certificate could be checked"))
    return Design(k, "mixed", method + ": the central H-infinity controllers", check.h2, h2_opt, [check],
                  time.perf_counter() - t0, notes)


# ---------------------------------------------------------------------------------------
# Closed-loop analysis of a fixed controller
def _closed_loop_matrices(p: GeneralizedPlant, k: Controller) -> tuple[np.ndarray, ...]:
    """A, B, C, D of the plant closed by the controller (w to z), with D22 taken as
    zero: the convention of the LMIs here, whose controllers are shifted for D22 by
    :func:`_undo_d22` (synthesis.verify.closed_loop is the plant's own loop)."""
    om = np.block([[k.A, k.B], [k.C, k.D]])
    a0, bb, cb, b0, d21b, c0, d12b = _closed_loop_pieces(p, k.order)
    return a0 + bb @ om @ cb, b0 + bb @ om @ d21b, c0 + d12b @ om @ cb, p.D11 + d12b @ om @ d21b


def _analysis(p: GeneralizedPlant, k: Controller, gamma: float | None):
    """Closed-loop Lyapunov matrix for a fixed controller: the least gamma (None) or, at
    a given gamma, the matrix with the largest margin (the stable design's start)."""
    acl, bcl, ccl, dcl = _closed_loop_matrices(p, k)
    m = acl.shape[0]
    n, nw, nu, nz, ny = p.sizes
    pl = cp.Variable((m, m), symmetric=True)
    g = cp.Variable() if gamma is None else gamma
    margin = STRICT if gamma is None else cp.Variable()
    brl = cp.bmat([[acl.T @ pl + pl @ acl, pl @ bcl, ccl.T],
                   [bcl.T @ pl, -g * np.eye(nw), dcl.T], [ccl, dcl, -g * np.eye(nz)]])
    cons = [_sym(brl) << -margin * np.eye(m + nw + nz), pl >> margin * np.eye(m)]
    if gamma is None:
        return cp.Problem(cp.Minimize(g), cons), pl, g
    cons.append(pl << 1e4 * np.eye(m))
    return cp.Problem(cp.Maximize(margin), cons), pl, g

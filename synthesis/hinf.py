"""Full-order H-infinity output feedback in the *elimination* form of Gahinet &
Apkarian (1994).

Where the plant is regular, its two LMIs are solved by their Riccati equations
(:mod:`synthesis.riccati`: the infimum by bisection, the central controller, a
bounded-real certificate checked here; 0.3 s at 30 states where the SDP takes 20 s);
else, and where that certificate cannot be checked (COMPleib HE6), as an SDP: only the
two Lyapunov blocks R and S are variables, the cheapest form (one SDP takes 43 s at 40
states with Clarabel; larger plants are reduced or split by :mod:`synthesis.design`).
The controller is recovered afterwards from a closed-loop Lyapunov matrix built with
well-conditioned factors of I - S R, by the explicit formula of Skelton, Iwasaki &
Grigoriadis; when the plant leaves too little margin for it, the full SGC change of
variables is solved instead (its centring stepping up to 10 % above the optimum for
singular plants, whose infimum needs unbounded gains); a plant that defeats this is
solved again without Clarabel's chordal decomposition, and then regularized.
"""

from __future__ import annotations

import dataclasses
import time

import cvxpy as cp
import numpy as np
import scipy.linalg as sla

from . import riccati
from .errors import SynthesisError, SynthesisTimeout
from .lmi import (
    RELAX,
    STRICT,
    Design,
    _channel_scales,
    _channels_scaled,
    _channels_unscaled,
    _closed_loop_matrices,
    _closed_loop_pieces,
    _condition,
    _Conditioned,
    _null,
    _solve,
    _sym,
    log,
)
from .plant import GeneralizedPlant, require_stabilizable
from .sgc import _sgc_blocks, _sgc_controller, _sgc_hinf, _sgc_variables
from .verify import VERIFY_SLACK, Controller, verify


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
                         deadline: float | None = None) -> Design:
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
    A controller stable by itself is :func:`synthesis.stable.hinf_stable_output_feedback`'s."""
    return _hinf_output_feedback(plant, relax, regularization, deadline)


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

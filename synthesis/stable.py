"""H-infinity output feedback with a controller that is stable by itself: for a fixed
closed-loop Lyapunov matrix, the bounded-real LMI and a Lyapunov inequality on the
controller's own dynamics, both affine in the controller."""

from __future__ import annotations

import dataclasses
import time

import cvxpy as cp
import numpy as np
import scipy.linalg as sla

from . import riccati
from .errors import SynthesisError, SynthesisTimeout
from .hinf import _bounded_real, _centred, _elimination, _lyapunov_from, _split
from .lmi import RELAX, Design, _analysis, _closed_loop_matrices, _condition, _solve, _sym, _undo_d22
from .plant import GeneralizedPlant
from .verify import VERIFY_SLACK, Controller, Verification, verify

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

"""What every LMI synthesis method shares (cvxpy with Clarabel): the solver's settings,
the :class:`Design` each returns, the plant's conditioning and its undoing on the
controller, the closed loop of a controller, and its analysis LMIs.

The methods, one module each:

- :mod:`synthesis.state_feedback`: u = K x from X > 0 and W = K X; given several
  plants they share X (quadratic stability), which makes one gain robust for the set;
- :mod:`synthesis.hinf`: full-order H-infinity output feedback in the elimination form
  of Gahinet & Apkarian (1994), by Riccati equations where the plant is regular, else
  as an SDP, with the controller recovered explicitly or in the full change of
  variables, and regularized where a singular plant defeats the solver;
- :mod:`synthesis.stable`: the same for a controller that is stable by itself;
- :mod:`synthesis.h2`: H2 and mixed H2 / H-infinity in the change of variables of
  Scherer, Gahinet & Chilali (1997) (:mod:`synthesis.sgc`), where several objectives
  share one controller.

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

import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import cvxpy as cp
import numpy as np
import scipy.linalg as sla

from .errors import SynthesisError, SynthesisTimeout
from .plant import GeneralizedPlant, balance_states, check_assumptions
from .verify import Controller, Verification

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

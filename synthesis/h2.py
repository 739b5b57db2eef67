"""H2 and mixed H2 / H-infinity output feedback in the change of variables of SGC
(1997) (:mod:`synthesis.sgc`), where several objectives share one controller."""

from __future__ import annotations

import time
from collections.abc import Sequence

import cvxpy as cp
import numpy as np

from . import riccati
from .errors import SynthesisError
from .lmi import Design, _closed_loop_matrices, _condition, _solve
from .plant import GeneralizedPlant, require_stabilizable
from .sgc import _sgc_controller, _sgc_h2, _sgc_hinf, _sgc_variables
from .verify import Controller, verify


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

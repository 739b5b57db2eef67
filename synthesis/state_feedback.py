"""State feedback u = K x by LMIs, H-infinity or H2: X > 0 and W = K X; given several
plants they share X (quadratic stability), which makes one gain robust for the set."""

from __future__ import annotations

import time
from collections.abc import Sequence

import cvxpy as cp
import numpy as np

from .errors import SynthesisError
from .lmi import STRICT, Design, _condition, _pinned, _solve, _sym, _time_scaled
from .plant import GeneralizedPlant
from .verify import Controller, verify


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

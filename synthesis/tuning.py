"""Fixed-order H-infinity design over a set of plants, by nonsmooth optimization.

The LMI methods give full-order controllers and, for a set of plants, alternate
between Lyapunov matrices and the controller (V-K), whose steps a lightly damped
suspension leaves without margin. Here the controller's matrices
Omega = [[Ak, Bk], [Ck, Dk]] of a chosen order are the variables and the worst
closed-loop H-infinity norm over the plants, computed exactly (Hamiltonian method),
is minimized directly: BFGS with a weak Wolfe line search, which converges on such
nonsmooth max functions (Lewis & Overton 2013; the approach of Apkarian & Noll's
structured H-infinity synthesis). The gradient of one plant's norm is exact: at the
peak frequency w, with the largest singular triple (s, u, v) of T(jw),
ds = Re(u^H L dOmega R v), L and R the loop's sensitivities to Omega.

Every step keeps every closed loop stable (an unstable trial step is too long), so a
start that stabilizes every plant gives a controller that does. The result is then
certified plant by plant: a Lyapunov matrix of the bounded-real LMI at the worst norm
plus CERTIFICATE_MARGIN, found by Riccati equations and checked here in double
precision (:func:`synthesis.riccati.bounded_real_certificate`, or on the loop's
balanced minimal part). Where a plant's certificate is not found, the bound reported
is the worst achieved norm, and the notes say which plant and why.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
from threadpoolctl import threadpool_limits

from . import riccati
from .errors import SynthesisError
from .lmi import Design, _channels_scaled, _closed_loop_pieces, _condition, _time_scaled, _undo_d22
from .plant import GeneralizedPlant
from .verify import Controller, closed_loop, hinf_norm, is_stable, verify

ITERATIONS = 120               # BFGS iterations at most (the quad's 13-plant set: 41.6 at 100, 39.8 at 381)
STALL = 1e-3                   # stop when 20 iterations gain less than this share of the norm
CERTIFICATE_MARGIN = 1e-3      # the certified bound sits this much above the worst achieved norm
PAD_COUPLING = 1e-2            # added states start this weakly coupled (relative to the start's)


@dataclass(frozen=True)
class _Loop:
    """One plant's closed loop, affine in Omega (lmi._closed_loop_pieces), D22 = 0."""

    pieces: tuple[np.ndarray, ...]
    d11: np.ndarray

    def matrices(self, om: np.ndarray):
        a0, bb, cb, b0, d21b, c0, d12b = self.pieces
        return (a0 + bb @ om @ cb, b0 + bb @ om @ d21b, c0 + d12b @ om @ cb, self.d11 + d12b @ om @ d21b)

    def norm_and_gradient(self, om: np.ndarray) -> tuple[float, np.ndarray]:
        """The closed loop's H-infinity norm (inf when unstable) and its gradient in
        Omega at the peak (a subgradient where the peak is not unique)."""
        a, b, c, d = self.matrices(om)
        gamma, w = hinf_norm(a, b, c, d)
        if not np.isfinite(gamma):
            return np.inf, np.zeros_like(om)
        _, bb, cb, _, d21b, _, d12b = self.pieces
        if np.isfinite(w):
            jw = 1j * w * np.eye(len(a))
            x = np.linalg.solve(jw - a, b)
            t = c @ x + d
        else:
            t = d.astype(complex)
        u, _, vh = np.linalg.svd(t)
        u1, v1 = u[:, 0], vh[0].conj()
        if np.isfinite(w):
            y = np.linalg.solve((jw - a).conj().T, c.T @ u1)
            left = d12b.T @ u1 + bb.T @ y
            right = cb @ (x @ v1) + d21b @ v1
        else:
            left, right = d12b.T @ u1, d21b @ v1
        return float(gamma), np.real(np.conj(left)[:, None] * right[None, :])


def _worst(loops: Sequence[_Loop], om: np.ndarray, stable_controller: bool, nk: int):
    """The worst norm over the loops and the gradient of the plant that sets it."""
    if stable_controller and nk and np.linalg.eigvals(om[:nk, :nk]).real.max() >= 0:
        return np.inf, np.zeros_like(om)
    best, grad = -np.inf, None
    for loop in loops:
        f, g = loop.norm_and_gradient(om)
        if f > best:
            best, grad = f, g
        if not np.isfinite(f):
            break
    return best, grad


def _weak_wolfe(fg: Callable, x, f, g, d, c1=1e-4, c2=0.5, steps=40):
    """A step t along d with f(x + t d) <= f + c1 t g'd and g(x + t d)'d >= c2 g'd, by
    bracketing (Lewis & Overton's line search for nonsmooth functions); None if none."""
    lo, hi, t, slope = 0.0, np.inf, 1.0, float(g @ d)
    for _ in range(steps):
        fn, gn = fg(x + t * d)
        if not fn <= f + c1 * t * slope:       # also an unstable loop (inf)
            hi = t
        elif gn @ d < c2 * slope:
            lo = t
        else:
            return t, fn, gn
        t = 0.5 * (lo + hi) if np.isfinite(hi) else 2.0 * t
    return (lo, *fg(x + lo * d)) if lo > 0 else None


def _bfgs(fg: Callable, x0: np.ndarray, iterations: int, deadline: float | None) -> tuple[np.ndarray, list[float], str]:
    """Nonsmooth BFGS from x0 (where fg is finite); the history of the worst norm and
    why it stopped."""
    x = x0.copy()
    f, g = fg(x)
    h = np.eye(len(x)) / max(np.linalg.norm(g), 1e-300)
    history, why = [f], f"{iterations} iterations"
    for it in range(iterations):
        if deadline is not None and time.perf_counter() > deadline:
            why = "the time limit"
            break
        d = -h @ g
        if g @ d >= 0:                      # H lost positive definiteness: restart
            h = np.eye(len(x)) / max(np.linalg.norm(g), 1e-300)
            d = -h @ g
        step = _weak_wolfe(fg, x, f, g, d)
        if step is None or step[0] == 0:
            why = "no step lowers the worst norm (a local minimum)"
            break
        t, fn, gn = step
        s, y = t * d, gn - g
        x, f, g = x + s, fn, gn
        history.append(f)
        sy = float(s @ y)
        if sy > 1e-300 * np.linalg.norm(s) * np.linalg.norm(y):
            if it == 0:
                h = np.eye(len(x)) * sy / float(y @ y)
            rho = 1.0 / sy
            hy = h @ y
            h = h - rho * (np.outer(s, hy) + np.outer(hy, s)) + (rho ** 2 * float(y @ hy) + rho) * np.outer(s, s)
        if len(history) > 20 and history[-21] - f < STALL * f:
            why = f"less than {STALL:g} of the norm gained in 20 iterations"
            break
    return x, history, why


def require_one_shape(plants: Sequence[GeneralizedPlant]) -> None:
    """A set of plants one controller is for: the same disturbances, controls,
    performance outputs and measurements."""
    first = plants[0]
    if any(p.sizes[1:] != first.sizes[1:] or p.measurements != first.measurements
           or p.controls != first.controls for p in plants):
        raise SynthesisError("a robust design needs plants with the same channels")


def _balanced_states(k: Controller) -> Controller:
    """``k`` with each state scaled so that it reads the measurements and drives the
    controls with one size (a filter written in physical units can have entries 1 and
    8e5 for one state: BFGS's first steps would see only the large ones)."""
    if not k.order:
        return k
    rows, cols = np.linalg.norm(k.B, axis=1), np.linalg.norm(k.C, axis=0)
    t = np.where((rows > 0) & (cols > 0), np.sqrt(cols / np.where(rows > 0, rows, 1.0)), 1.0)
    return Controller(t[:, None] * k.A / t, t[:, None] * k.B, k.C / t, k.D, k.inputs, k.outputs)


def padded(k: Controller, order: int, frequencies_rad_s: Sequence[float]) -> Controller:
    """``k`` with states added up to ``order``: resonators (damping 0.5) at the given
    frequencies, and a real pole for an odd state left, weakly coupled so that the
    tuning can use them (a state not coupled at all has a zero gradient)."""
    extra = order - k.order
    if extra <= 0:
        return k
    blocks, freqs = [], list(frequencies_rad_s) or [1.0]
    i = 0
    while sum(b.shape[0] for b in blocks) < extra:
        w = freqs[i % len(freqs)]
        if extra - sum(b.shape[0] for b in blocks) >= 2:
            blocks.append(np.array([[0.0, w], [-w, -w]]))
        else:
            blocks.append(np.array([[-w]]))
        i += 1
    a_pad = sla.block_diag(*blocks)
    nu, ny = k.D.shape
    rng = np.random.default_rng(0)
    scale = PAD_COUPLING * max(np.abs(k.B).max(initial=0), np.abs(k.C).max(initial=0), np.abs(k.D).max(initial=0), 1e-12)
    b_pad = scale * rng.standard_normal((extra, ny))
    c_pad = scale * rng.standard_normal((nu, extra))
    return Controller(sla.block_diag(k.A, a_pad), np.vstack([k.B, b_pad]), np.hstack([k.C, c_pad]), k.D,
                      k.inputs, k.outputs)


@dataclass(frozen=True)
class Certificate:
    """A plant's closed loop certified below ``gamma`` by the Lyapunov matrix ``lyap``,
    checked here: the bounded-real LMI's largest eigenvalue is ``violation`` of its norm
    (below 0); or why not (``lyap`` None)."""

    plant: str
    gamma: float
    achieved: float
    lyap: np.ndarray | None
    violation: float = np.inf
    how: str = ""
    minimal: bool = False       # ``lyap`` is of the balanced minimal part, checked there

    @property
    def holds(self) -> bool:
        return self.lyap is not None and (self.minimal or self.violation < 0)


def certify(plant: GeneralizedPlant, k: Controller, gamma: float, achieved: float | None = None) -> Certificate:
    """A bounded-real Lyapunov matrix of the closed loop at ``gamma``, checked in double
    precision, on the whole loop or on its balanced minimal part. ``achieved``: the
    loop's H-infinity norm, when the caller has it."""
    cl = closed_loop(plant, k)
    if achieved is None:
        achieved, _ = hinf_norm(cl.A, cl.B, cl.C, cl.D)
    if not np.isfinite(achieved):
        return Certificate(plant.name, gamma, achieved, None, how="the closed loop is unstable")
    if achieved >= gamma:
        return Certificate(plant.name, gamma, achieved, None, how=f"its norm {achieved:.6g} is not below {gamma:.6g}")
    lyap = riccati.bounded_real_certificate(cl.A, cl.B, cl.C, cl.D, gamma, achieved)
    if lyap is not None:
        return Certificate(plant.name, gamma, achieved, lyap, riccati.violation(cl.A, cl.B, cl.C, cl.D, lyap, gamma))
    minimal = riccati.minimal_part_certificate(cl.A, cl.B, cl.C, cl.D, gamma, achieved)
    if minimal is not None:
        return Certificate(plant.name, gamma, achieved, minimal.lyap,
                           how=f"on its balanced minimal part ({minimal.dropped} states dropped, "
                           f"bound {minimal.tail:.2g})", minimal=True)
    return Certificate(plant.name, gamma, achieved, None,
                       how="no Lyapunov matrix that checks in double precision was found")


def tune(plants: Sequence[GeneralizedPlant], start: Controller, *, order: int | None = None,
         iterations: int = ITERATIONS, stable_controller: bool = False,
         time_limit: float | None = None) -> Design:
    """One controller of ``order`` states (the start's by default, padded by
    :func:`padded`) minimizing the worst H-infinity norm over ``plants``, from a
    ``start`` that stabilizes them all (and is stable itself when
    ``stable_controller``); certified on each plant (see the module's doc).
    ``time_limit`` (s) stops the optimization with its best controller."""
    t0 = time.perf_counter()
    deadline = None if time_limit is None else t0 + time_limit
    first = plants[0]
    require_one_shape(plants)
    if any(not np.array_equal(p.D22, first.D22) for p in plants):
        raise SynthesisError("a set of plants to tune for needs one D22")
    if stable_controller and start.unstable_poles:
        raise SynthesisError(f"a stable controller is tuned from a stable start; this one has "
                             f"{start.unstable_poles} unstable pole(s)")
    if order is not None and order < start.order:
        raise SynthesisError(f"a controller of {order} states cannot be tuned from a start of {start.order} "
                             "(states are added to a start, never taken away): start from one of at most "
                             f"{order} states")
    cond = _condition(first)
    alpha, su, sy = cond.time_scale, cond.control_scale, cond.measurement_scale
    scaled = [_time_scaled(_channels_scaled(q, su, sy), alpha) for q in plants]
    k = _undo_d22(start, -first.D22)
    k = Controller(k.A / alpha, k.B / (alpha * sy), k.C / su[:, None], k.D / su[:, None] / sy)
    poles = np.abs(np.linalg.eigvals(scaled[0].A))        # added states resonate across the plant's band
    band = np.geomspace(max(poles.min(), 1e-3), poles.max(), 6) if len(poles) else []
    k = padded(_balanced_states(k), order if order is not None else k.order, band)
    nk = k.order
    loops = [_Loop(_closed_loop_pieces(q, nk), q.D11) for q in scaled]
    shape = (nk + first.sizes[2], nk + first.sizes[4])
    counted = [0]

    def fg(x):
        counted[0] += 1
        f, g = _worst(loops, x.reshape(shape), stable_controller, nk)
        return f, g.ravel()

    om0 = np.block([[k.A, k.B], [k.C, k.D]])
    unstable = [q.name for q, loop in zip(plants, loops) if not is_stable(loop.matrices(om0)[0])]
    if unstable:
        raise SynthesisError(f"the start controller leaves {', '.join(unstable[:3])}"
                             f"{' ...' if len(unstable) > 3 else ''} unstable")
    with threadpool_limits(limits=1, user_api="blas"):      # small matrices: threads cost 1.5x
        x, history, why = _bfgs(fg, om0.ravel(), iterations, deadline)
    om = x.reshape(shape)
    tuned = cond.controller(Controller(om[:nk, :nk], om[:nk, nk:], om[nk:, :nk], om[nk:, nk:]), first)
    checks = [verify(q, tuned) for q in plants]
    worst = max(c.hinf for c in checks)
    gamma = worst * (1 + CERTIFICATE_MARGIN)
    certificates = [certify(q, tuned, gamma, c.hinf) for q, c in zip(plants, checks)]
    missing = [c for c in certificates if not c.holds]
    notes = [f"tuned from {history[0]:.6g} to {history[-1]:.6g} in {len(history) - 1} BFGS iterations "
             f"({counted[0]} evaluations of {len(plants)} closed loops); stopped by {why}"]
    held = [c for c in certificates if c.holds]
    if held:
        largest = max((c.violation for c in held if not c.minimal), default=np.nan)
        notes.append(f"certified below {gamma:.6g} on {len(held)} of {len(plants)} plants by Lyapunov matrices "
                     f"checked here (largest LMI eigenvalue {largest:.2g} of its norm)"
                     + "".join(f"; {c.plant} {c.how}" for c in held if c.how))
    notes += [f"{c.plant}: not certified ({c.how}); the bound is the worst achieved norm" for c in missing]
    bound = worst if missing else gamma
    return Design(tuned, "hinf", f"fixed-order H-infinity tuning (nonsmooth BFGS) over {len(plants)} plants, "
                  f"order {nk}", bound, history[-1], checks, time.perf_counter() - t0, notes, "tuned to")

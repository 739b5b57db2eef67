"""One entry point for output-feedback design on plants of any size.

:func:`synthesize` splits the plant into decoupled parts where it has them (a
suspension's longitudinal-pitch, transverse-roll, vertical and yaw groups share no
state, input or output: each is solved alone and the controller is block diagonal,
which is exact for H-infinity, whose closed-loop norm is then the largest of the
parts'), reduces each part by balanced truncation when it is larger than
``max_states`` (error bound reported), designs by the LMI methods
(:mod:`synthesis.hinf`, :mod:`synthesis.stable`, :mod:`synthesis.h2`; what they share in
:mod:`synthesis.lmi`), and verifies the assembled controller on the full plant.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
from scipy.sparse.csgraph import connected_components

from . import tuning
from .errors import SynthesisError
from .h2 import h2_output_feedback, mixed_output_feedback
from .hinf import hinf_output_feedback
from .lmi import RELAX, Design
from .plant import KEYS, GeneralizedPlant, require_stabilizable
from .reduce import balanced_truncation
from .stable import hinf_stable_output_feedback
from .verify import Controller, verify

MAX_STATES = 30        # above this a part is reduced before synthesis (cost ~ n^6)


@dataclass(frozen=True)
class Part:
    plant: GeneralizedPlant
    states: list[int]
    disturbances: list[int]
    controls: list[int]
    performance: list[int]
    measurements: list[int]

    def of(self, plant: GeneralizedPlant, name: str) -> Part:
        """The same part (same indices) of another plant of the same shape."""
        x, w, u, z, y = self.states, self.disturbances, self.controls, self.performance, self.measurements
        sub = GeneralizedPlant(
            plant.A[np.ix_(x, x)], plant.B1[np.ix_(x, w)], plant.B2[np.ix_(x, u)],
            plant.C1[np.ix_(z, x)], plant.C2[np.ix_(y, x)], plant.D11[np.ix_(z, w)],
            plant.D12[np.ix_(z, u)], plant.D21[np.ix_(y, w)], plant.D22[np.ix_(y, u)],
            tuple(plant.disturbances[i] for i in w), tuple(plant.controls[i] for i in u),
            tuple(plant.performance[i] for i in z), tuple(plant.measurements[i] for i in y),
            name=name)
        return Part(sub, x, w, u, z, y)


def decouple(plant: GeneralizedPlant, rtol: float = 1e-12) -> list[Part]:
    """The plant's independent parts: connected components of the graph joining states,
    disturbances, controls, performance outputs and measurements by nonzero entries."""
    n, nw, nu, nz, ny = plant.sizes
    big = np.block([[plant.A, plant.B1, plant.B2],
                    [plant.C1, plant.D11, plant.D12],
                    [plant.C2, plant.D21, plant.D22]])
    rows = n + nz + ny        # row nodes: states' derivatives, z, y
    cols = n + nw + nu        # column nodes: states, w, u
    tol = rtol * max(np.abs(big).max(), 1e-300)
    adj = np.zeros((rows + cols, rows + cols), dtype=bool)
    adj[:rows, rows:] = np.abs(big) > tol
    for i in range(n):        # a state's row and column are one node
        adj[i, rows + i] = True
    count, label = connected_components(adj, directed=False)
    parts = []
    for c in range(count):
        r_idx = np.flatnonzero(label[:rows] == c)
        c_idx = np.flatnonzero(label[rows:] == c)
        states = [int(i) for i in c_idx if i < n]
        w = [int(i - n) for i in c_idx if n <= i < n + nw]
        u = [int(i - n - nw) for i in c_idx if i >= n + nw]
        z = [int(i - n) for i in r_idx if n <= i < n + nz]
        y = [int(i - n - nz) for i in r_idx if i >= n + nz]
        if not (u or y) and not (w and z):
            continue          # nothing to control and nothing to weigh
        parts.append(Part(plant, states, w, u, z, y).of(plant, f"{plant.name}[{c}]"))
    return parts


def synthesize(plant: GeneralizedPlant, objective: str = "hinf", *, gamma_max: float | None = None,
               max_states: int = MAX_STATES, reduce_to: int | None = None,
               split: bool = True, relax: float = RELAX, time_limit: float | None = None,
               stable_controller: bool = False) -> Design:
    """Output-feedback design ('hinf', 'h2' or 'mixed' with ``gamma_max``), verified on
    the full plant. Parts above ``max_states`` (or every part, to ``reduce_to``) are
    reduced by balanced truncation first. A plant that no output feedback can
    stabilize (not stabilizable or not detectable) is refused first, with the modes
    that make it so.

    An H-infinity controller is certified within ``relax`` of each part's optimum (a
    larger relax gives a less finely tuned controller). ``time_limit`` (s) stops the
    design: a regularization search keeps its best verified controller, anything else
    raises SynthesisTimeout saying where it stopped. ``stable_controller`` (H-infinity):
    every part whose controller has unstable poles is designed again for one that has
    none, the cost in gamma in the notes (:func:`synthesis.stable.hinf_stable_output_feedback`)."""
    if not isinstance(plant, GeneralizedPlant):
        raise SynthesisError(f"plant is {type(plant).__name__}: a GeneralizedPlant (synthesis.plant) is designed for")
    t0 = time.perf_counter()
    deadline = None if time_limit is None else t0 + time_limit
    require_stabilizable(plant)
    parts = decouple(plant) if split else [Part(plant, *(list(range(k)) for k in plant.sizes))]
    n, nw, nu, nz, ny = plant.sizes
    notes = []
    if stable_controller and objective != "hinf":
        raise SynthesisError(f"a stable controller is designed for H-infinity, not {objective!r}")
    if split and len(parts) > 1:
        notes.append(f"{len(parts)} decoupled parts of {', '.join(str(p.plant.sizes[0]) for p in parts)} states")
    blocks, bounds, optima = [], [], []
    for part in parts:
        sub = part.plant
        if _nothing_to_design([sub]):
            continue
        target = reduce_to if reduce_to is not None else (max_states if sub.sizes[0] > max_states else None)
        d = _design_part(sub, objective, gamma_max, target, notes, relax, deadline, stable_controller)
        blocks.append((part, d.controller))
        bounds.append(d.gamma_bound)
        optima.append(d.gamma_optimal)
    k = _assemble(blocks, nu, ny, plant)
    if not blocks:
        # no part joins a control and a measurement to a weighted channel: nothing to design
        v = verify(plant, k)
        notes.append("no control reaches a weighted channel through a measurement: the zero controller")
        return Design(k, objective, "none needed", v.hinf, v.hinf, [v], time.perf_counter() - t0, notes)
    h2_like = objective in ("h2", "mixed")
    check = verify(plant, k)
    reduced = [n for n in notes if "balanced truncation" in n]
    if reduced:
        notes.append(f"verified on the full plant: achieved H-infinity {check.hinf:.6g}")
    combine = (lambda v: float(np.sqrt(np.sum(np.square(v))))) if h2_like else max
    return Design(k, objective, "output feedback LMI" + (" by parts" if len(blocks) > 1 else ""),
                  combine(bounds), combine(optima), [check], time.perf_counter() - t0, notes)


def synthesize_robust(plants: list[GeneralizedPlant], *, start: Controller | None = None,
                      order: int | None = None, max_states: int = MAX_STATES,
                      iterations: int = tuning.ITERATIONS, time_limit: float | None = None,
                      stable_controller: bool = False) -> Design:
    """One H-infinity controller for every plant of the set (the nominal first), tuned
    by :func:`synthesis.tuning.tune` and certified on each plant; for a set of one
    plant, a controller of a fixed ``order``.

    The tuning starts from ``start`` (e.g. the classical loops the design replaces),
    which must stabilize every plant, padded to ``order`` states. Without it, the
    plants are split by the union of their couplings (a part is independent in every
    plant, so the block-diagonal controller's worst norm is the largest part's), and
    each part starts from its nominal design, made further from its optimum until it
    stabilizes every plant (:func:`_robust_start`; parts above ``max_states`` reduced
    for it). ``time_limit`` (s) stops the tuning with its best controller."""
    if not (isinstance(plants, (list, tuple)) and plants and all(isinstance(p, GeneralizedPlant) for p in plants)):
        raise SynthesisError(f"plants are {type(plants).__name__} {str(plants)[:40]}: a non-empty list of "
                             "GeneralizedPlant (synthesis.plant), the nominal first, is designed for")
    t0 = time.perf_counter()
    deadline = None if time_limit is None else t0 + time_limit

    def left():
        return None if deadline is None else max(deadline - time.perf_counter(), 0.0)
    first = plants[0]
    tuning.require_one_shape(plants)
    if start is not None:
        d = tuning.tune(plants, start, order=order, iterations=iterations, time_limit=left(),
                        stable_controller=stable_controller)
        return dataclasses.replace(d, solve_time_s=time.perf_counter() - t0,
                                   notes=[f"started from the given controller ({start.order} states)"] + d.notes)
    union = first._replace(**{k: sum(np.abs(getattr(p, k)) for p in plants) for k in KEYS})
    blocks, bounds, optima, notes = [], [], [], []
    for part in decouple(union):
        subs = [part.of(p, f"{p.name}[part]").plant for p in plants]
        if _nothing_to_design(subs):
            continue
        k0 = _robust_start(subs, max_states, notes, deadline, stable_controller)
        d = tuning.tune(subs, k0, order=order, iterations=iterations, time_limit=left(),
                        stable_controller=stable_controller)
        notes += d.notes
        blocks.append((part, d.controller))
        bounds.append(d.gamma_bound)
        optima.append(d.gamma_optimal)
    if not blocks:
        raise SynthesisError("no control reaches a weighted channel through a measurement")
    k = _assemble(blocks, first.sizes[2], first.sizes[4], first)
    return Design(k, "hinf", f"robust output feedback, tuned over {len(plants)} plants", max(bounds),
                  max(optima), [verify(p, k) for p in plants], time.perf_counter() - t0, notes, "tuned to")


# the relaxations tried for a start that stabilizes every plant of a robust set
START_RELAX = (0.1, 0.3, 1.0, 3.0)


def _robust_start(subs: list[GeneralizedPlant], max_states: int, notes: list[str],
                  deadline: float | None, stable_controller: bool = False) -> Controller:
    """The tuning's start without a given one: the nominal plant's own design (states
    the other plants couple in but the nominal does not would give it dead states).
    The tuning needs a closed loop that every plant keeps stable, and the optimal
    nominal design, tuned to the nominal plant's modes, may not be (the quad's optimal
    L/P controller is unstable with a top OSEM's gain 5 % high): then the nominal
    design is made further from its optimum, where the centring leaves it more margin,
    until it stabilizes them all."""
    for relax in (RELAX,) + START_RELAX:
        left = None if deadline is None else deadline - time.perf_counter()
        d = synthesize(subs[0], max_states=max_states, relax=relax, time_limit=left,
                       stable_controller=stable_controller)
        unstable = [q.name for q in subs if not verify(q, d.controller).stable]
        if not unstable:
            if relax != RELAX:
                notes.append(f"{subs[0].name}: the optimal nominal design destabilizes a plant of the set; "
                             f"started from the nominal design certified {100 * relax:g} % above its optimum "
                             f"({d.gamma_bound:.6g}), which stabilizes them all")
            return d.controller
    raise SynthesisError(f"{subs[0].name}: no nominal design up to {100 * START_RELAX[-1]:g} % above its optimum "
                         f"stabilizes every plant of the set ({', '.join(unstable)} unstable): "
                         "narrow the set, or start from a controller that stabilizes them all")


def _nothing_to_design(subs: list[GeneralizedPlant]) -> bool:
    """A part with nothing to weigh or nothing to act with gets the zero controller,
    which must leave it stable (in every plant of the set)."""
    sub = subs[0]
    if sub.controls and sub.measurements and sub.disturbances and sub.performance:
        return False
    unstable = [ev for q in subs for ev in np.linalg.eigvals(q.A) if ev.real >= 0]
    if unstable:
        modes = ", ".join(f"{ev:.4g}" for ev in unstable[:6])
        raise SynthesisError(f"{sub.name}: unstable modes (eigenvalues {modes} 1/s) that no weighted channel, "
                             "control or measurement reaches")
    return True


def _design_part(sub: GeneralizedPlant, objective: str, gamma_max: float | None, target: int | None,
                 notes: list[str], relax: float, deadline: float | None, stable_controller: bool) -> Design:
    """Design for one part, reduced to ``target`` states first; when the reduced design
    does not stabilize the part itself (lightly damped modes the truncation dropped),
    the order is raised by half, up to 2 x MAX_STATES, before the part is taken whole
    or the failure reported."""
    n = sub.sizes[0]
    while target is not None and target < n:
        red = balanced_truncation(sub, target)
        d = _design_one(red.plant, objective, gamma_max, relax, deadline, stable_controller)
        check = verify(sub, d.controller)
        notes.append(f"{sub.name}: {red}; on the part itself: "
                     + ("stable" if check.stable else "NOT stable") + f", H-infinity {check.hinf:.5g}")
        if check.stable:
            notes += [f"{sub.name}: {x}" for x in d.notes]
            return d
        target = int(np.ceil(1.5 * target))
        if target > 2 * MAX_STATES and target < n:
            notes.append(f"{sub.name}: reduction cannot keep its lightly damped modes below "
                         f"{2 * MAX_STATES} states; the design is not stabilizing (raise max_states)")
            return d
    d = _design_one(sub, objective, gamma_max, relax, deadline, stable_controller)
    notes += [f"{sub.name}: {x}" for x in d.notes]
    return d


def _design_one(p: GeneralizedPlant, objective: str, gamma_max: float | None, relax: float,
                deadline: float | None, stable_controller: bool) -> Design:
    if objective == "hinf":
        design = hinf_output_feedback(p, relax=relax, deadline=deadline)
        if stable_controller and design.controller.unstable_poles:     # again, for one with none
            return hinf_stable_output_feedback(p, design, deadline=deadline)
        return design
    if objective == "h2":
        return h2_output_feedback(p, deadline=deadline)
    if objective == "mixed":
        if gamma_max is None:
            raise SynthesisError("mixed H2 / H-infinity needs gamma_max, the H-infinity bound")
        return mixed_output_feedback(p, gamma_max=gamma_max, deadline=deadline)
    raise SynthesisError(f"unknown objective {objective!r} (expected hinf, h2 or mixed)")


def _assemble(blocks: list[tuple[Part, Controller]], nu: int, ny: int, plant: GeneralizedPlant) -> Controller:
    """Block-diagonal controller over all measurements and controls."""
    a = sla.block_diag(*[k.A for _, k in blocks]) if blocks else np.zeros((0, 0))
    nk = a.shape[0]
    b, c, d = np.zeros((nk, ny)), np.zeros((nu, nk)), np.zeros((nu, ny))
    o = 0
    for part, k in blocks:
        sl = slice(o, o + k.order)
        b[sl, part.measurements] = k.B
        c[np.ix_(part.controls, range(o, o + k.order))] = k.C
        d[np.ix_(part.controls, part.measurements)] = k.D
        o += k.order
    return Controller(a, b, c, d, plant.measurements, plant.controls)

"""The worst plant of a robust specification's box for a controller, by search.

A robust design is tuned and certified on a finite set of plants: the nominal and
each uncertain value at its two ends, one at a time. The box those values span holds
every combination, and the closed loop's H-infinity norm over it is largest where
several move at once (the quad's 4-state controller over its five OSEM gains and its
test mass: 41.50 on its 13 plants, 43.97 at a vertex). So the search looks where the
worst plant is likely to be:

1. every vertex of the box, where there are at most :data:`VERTEX_PARAMETERS` values
   (2^p plants), else :data:`CORNERS` vertices drawn at random;
2. :data:`INTERIOR` points drawn uniformly inside it;
3. a local maximization of the norm over the box (bounded Powell) from each of the
   :data:`LOCAL` worst points found.

What it gives is a lower bound on the worst case (a plant that exists), not an upper
one: no bound over every plant of the box is computed, and the result says so.

The stability margin (:func:`stability_margin`) is how far the box can grow, every
range times the same factor, before a vertex of it is unstable with the controller
(or no longer a model: a test mass so light its suspension has no equilibrium), found
on the factors of :data:`SCALES` and then by bisection: again a search over vertices,
not a proof for the plants between them.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass, field

import numpy as np
import scipy.optimize

from synthesis.verify import Controller, verify

from ..errors import WorkbenchError
from .spec import Box

VERTEX_PARAMETERS = 10   # every vertex up to this many uncertain values (1024 plants)
CORNERS = 256            # vertices drawn at random beyond that
INTERIOR = 30            # points drawn inside the box
LOCAL = 3                # local maximizations, from the worst points found
LOCAL_EVALUATIONS = 60   # plants each local maximization may evaluate
SCALES = (1.0, 1.5, 2.0, 3.0, 5.0, 10.0)   # box sizes tried for the stability margin, then bisected
NO_UPPER_BOUND = ("none: the search gives a worst plant that exists (a lower bound on the worst case); no bound "
                  "holding for every plant of the box is computed")


@dataclass(frozen=True)
class WorstCase:
    """The worst plant the search found for a controller over a box, and how it looked."""

    worst_found: float                  # the largest closed-loop H-infinity norm found (inf: a plant unstable)
    where: dict[str, float]             # the uncertain values there (SI), by address
    fractions: tuple[float, ...]        # the same as fractions of each range, in [-1, 1]
    bound: float                        # the design's bound on its own set, which the box is judged against
    above: int                          # points found above that bound
    vertices: int                       # how many plants of each kind were evaluated
    interior: int
    local: int
    evaluations: int
    seconds: float
    upper_bound: float | None = None    # a bound over every plant of the box, where one is computed
    upper_bound_how: str = NO_UPPER_BOUND
    norms: tuple[float, ...] = field(default=(), repr=False)   # every point's norm, in the order evaluated
    points: tuple[tuple[float, ...], ...] = field(default=(), repr=False)   # ... and where (fractions)

    def worst_points(self, above: float, most: int, apart: float = 0.2) -> list[np.ndarray]:
        """Up to ``most`` of the points whose norm exceeds ``above``, worst first, each at
        least ``apart`` (in fractions of the ranges, largest component) from those before."""
        chosen: list[np.ndarray] = []
        for k in np.argsort(self.norms)[::-1]:
            x = np.array(self.points[k])
            if self.norms[k] <= above or len(chosen) == most:
                break
            if all(np.max(np.abs(x - c)) >= apart for c in chosen):
                chosen.append(x)
        return chosen

    @property
    def holds(self) -> bool:
        """Whether no plant found exceeds the design's bound (the bound is then not refuted,
        which is not a proof over the box)."""
        return self.above == 0

    def to_dict(self) -> dict:
        return {"worst_found": self.worst_found if np.isfinite(self.worst_found) else None,
                "unstable_found": not np.isfinite(self.worst_found), "where": self.where,
                "bound_on_the_set": self.bound, "points_above_the_bound": self.above,
                "vertices": self.vertices, "interior": self.interior, "local_searches": self.local,
                "evaluations": self.evaluations, "seconds": self.seconds,
                "upper_bound": self.upper_bound, "upper_bound_how": self.upper_bound_how}

    def __str__(self) -> str:
        at = ", ".join(f"{a} = {v:.6g}" for a, v in self.where.items())
        verdict = (f"{self.above} of {self.evaluations} plants above the design's bound {self.bound:.6g}"
                   if self.above else f"none of {self.evaluations} plants above the design's bound {self.bound:.6g}")
        return (f"worst case over the box, by search ({self.vertices} vertices, {self.interior} inside, "
                f"{self.local} local maximizations): {self.worst_found:.6g} at {at}; {verdict}; upper bound over "
                f"the box: {self.upper_bound_how}")


def search_worst_case(box: Box, controller: Controller, bound: float, *, seed: int = 0,
                      interior: int = INTERIOR, local: int = LOCAL, time_limit: float | None = None) -> WorstCase:
    """The worst closed-loop H-infinity norm of ``controller`` over ``box`` found by the
    search of the module's description, judged against ``bound`` (the design's on its
    own set). ``time_limit`` (s) ends the search with what it found."""
    t0 = time.perf_counter()
    deadline = None if time_limit is None else t0 + time_limit
    p = len(box.values)
    rng = np.random.default_rng(seed)
    points: list[np.ndarray] = []
    norms: list[float] = []

    def norm(x: np.ndarray) -> float:
        x = np.clip(np.asarray(x, dtype=float), -1.0, 1.0)
        check = verify(box.plant(x), controller)
        points.append(x)
        norms.append(check.hinf if check.stable else np.inf)
        return norms[-1]

    def out_of_time() -> bool:
        return deadline is not None and time.perf_counter() > deadline

    corners = (list(itertools.product((-1.0, 1.0), repeat=p)) if p <= VERTEX_PARAMETERS
               else [tuple(rng.choice((-1.0, 1.0), p)) for _ in range(CORNERS)])
    done = {"vertices": 0, "interior": 0, "local": 0}
    for corner in corners:
        if out_of_time():
            break
        norm(np.array(corner))
        done["vertices"] += 1
    for x in rng.uniform(-1.0, 1.0, (interior, p)):
        if out_of_time():
            break
        norm(x)
        done["interior"] += 1
    finite = [k for k in np.argsort(norms)[::-1] if np.isfinite(norms[k])]
    for k in finite[:local]:
        if out_of_time() or not np.all(np.isfinite(norms)):
            break           # an unstable plant is the worst there is: nothing to maximize
        scipy.optimize.minimize(lambda x: -min(norm(x), 1e300), points[k], method="Powell",
                                bounds=[(-1.0, 1.0)] * p,
                                options={"maxfev": LOCAL_EVALUATIONS, "xtol": 1e-3, "ftol": 1e-6})
        done["local"] += 1
    worst = int(np.argmax(norms))
    x = points[worst]
    return WorstCase(float(norms[worst]), box.changed(x), tuple(float(v) for v in x), float(bound),
                     int(sum(n > bound for n in norms)), done["vertices"], done["interior"], done["local"],
                     len(norms), time.perf_counter() - t0, norms=tuple(norms),
                     points=tuple(tuple(float(v) for v in x) for x in points))


@dataclass(frozen=True)
class StabilityMargin:
    """How much larger than the box (every range times ``factor``) the vertices stay stable."""

    factor: float                  # the largest factor found with every vertex stable (0: the box itself fails)
    failed_at: float | None        # the least factor found with a vertex unstable or no model (None: none to SCALES[-1])
    why: str                       # what failed there
    vertices: int                  # vertices checked at each factor

    def to_dict(self) -> dict:
        return {"factor": self.factor, "failed_at": self.failed_at, "why": self.why, "vertices": self.vertices,
                "how": "vertices of the box scaled about the nominal (a search, not a proof)"}

    def __str__(self) -> str:
        if self.failed_at is None:
            return f"robust stability: every vertex stable up to {self.factor:g} x the box (the largest tried)"
        return (f"robust stability: every vertex stable up to {self.factor:.3g} x the box; at {self.failed_at:.3g} x "
                f"{self.why}")


def stability_margin(box: Box, controller: Controller, *, bisections: int = 6) -> StabilityMargin:
    """The box's stability margin for ``controller`` (see the module's description)."""
    p = len(box.values)
    corners = [np.array(c) for c in itertools.product((-1.0, 1.0), repeat=min(p, VERTEX_PARAMETERS))]
    if p > VERTEX_PARAMETERS:
        rng = np.random.default_rng(0)
        corners = [rng.choice((-1.0, 1.0), p) for _ in range(CORNERS)]

    def failure(scale: float) -> str | None:
        for c in corners:
            try:
                check = verify(box.plant(scale * c), controller)
            except WorkbenchError as err:
                return f"no model at {_at(box, scale * c)} ({err.message})"
            if not check.stable:
                return f"unstable at {_at(box, scale * c)}"
        return None

    stable, failed, why = 0.0, None, ""
    for scale in SCALES:
        why = failure(scale)
        if why is not None:
            failed = scale
            break
        stable = scale
    if failed is None:
        return StabilityMargin(stable, None, "", len(corners))
    for _ in range(bisections if stable > 0 else 0):
        middle = (stable + failed) / 2
        said = failure(middle)
        if said is None:
            stable = middle
        else:
            failed, why = middle, said
    return StabilityMargin(stable, failed, why, len(corners))


def _at(box: Box, fractions: np.ndarray) -> str:
    return ", ".join(f"{a} = {v:.4g}" for a, v in box.changed(fractions).items())

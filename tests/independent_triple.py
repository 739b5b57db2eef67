"""An independent triple pendulum: data the workbench did not make.

Three rigid bodies hang in a chain from the ground, each link four steel wires, in the
mechanics of tests/independent_mechanics.py (no idworkbench physics). The same
suspension is written as an idworkbench model by :func:`workbench_model`, and
:func:`measure` makes transfer functions from forces and torques on the top mass to
the motion of the top and bottom masses, with a hidden effect written in this
model's own terms (:func:`with_truth`), at 1 % noise.
"""

from __future__ import annotations

import numpy as np

import idworkbench as iw
import independent_mechanics as mech
from idworkbench.data.measurement import TransferData
from independent_mechanics import DOFS, G, Suspension, Truth, Wire  # noqa: F401  (Suspension: for the tests, as T.Suspension)

E_STEEL = 2.0e11
BODIES = ("top", "mid", "bot")


def _wires() -> tuple[Wire, ...]:
    """The 12 wires; points 5 mm above and below the COMs."""
    out = []
    chain = [("ground", "top", 0.12, 0.10, 3.0e-4), ("top", "mid", 0.10, 0.09, 2.5e-4),
             ("mid", "bot", 0.09, 0.08, 2.2e-4)]
    for upper, lower, y, x, r in chain:
        for sx in (1, -1):
            for sy in (1, -1):
                pu = (sx * x, sy * y, 0.0 if upper == "ground" else -0.005)
                out.append(Wire(upper, pu, lower, (sx * x, sy * y, 0.005), r, E_STEEL))
    return tuple(out)


DESIGN = Truth(bodies=BODIES,
               mass={"top": 12.0, "mid": 12.0, "bot": 16.0},
               inertia={"top": (0.12, 0.08, 0.15), "mid": (0.12, 0.08, 0.15), "bot": (0.10, 0.09, 0.09)},
               com={b: (0.0, 0.0, 0.0) for b in BODIES},
               axes_roll={b: 0.0 for b in BODIES},
               origin={"top": (0.0, 0.0, -0.40), "mid": (0.0, 0.0, -0.75), "bot": (0.0, 0.0, -1.10)},
               wires=_wires())


def with_truth(**changes) -> Truth:
    return mech.changed(DESIGN, **changes)


def workbench_model() -> iw.Model:
    """The same suspension, as a scientist would write it for the workbench (design
    lengths: the stages hang at their design positions)."""
    t = DESIGN
    stages = {"ground": iw.Stage(fixed=True)}
    for body in BODIES:
        stages[body] = iw.Stage(mass=t.mass[body], inertia=t.inertia[body], position=t.origin[body])
    springs = {}
    for i, w in enumerate(t.wires):
        link = {"ground": "w1", "top": "w2", "mid": "w3"}[w.upper]
        springs[f"{link}_{i % 4}"] = iw.Wire(upper_stage=w.upper, upper_position=w.upper_point,
                                            lower_stage=w.lower, lower_position=w.lower_point,
                                            youngs_modulus=w.youngs, radius=w.radius, loss_angle=t.loss)
    return iw.Model(name="triple", gravity=G, stages=stages, springs=springs)


def measure(truth: Truth, seed: int, freqs_hz=None, noise: float = 0.01) -> TransferData:
    """Forces and torques on the top mass to the motion of top and bottom, 300 lines
    0.2-30 Hz, 1 % noise above a floor at 1e-4 of each channel's peak."""
    f = np.geomspace(0.2, 30.0, 300) if freqs_hz is None else np.asarray(freqs_hz)
    outputs = [f"{b}_{d}" for b in ("top", "bot") for d in DOFS]
    return mech.measure(truth, seed, f, outputs, "independent triple", noise=noise)

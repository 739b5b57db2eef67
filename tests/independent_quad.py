"""An independent quadruple pendulum: the 2005 quad in the mechanics of
tests/independent_mechanics.py (its own energy, equilibrium, blades and loss; no
idworkbench physics), from the design numbers of quadopt.m v14 as
shared/references/quad-2005.md lists them.

Four stages (top mass, UIM, PUM, test mass) hang from the structure: link 1 two steel
wires from two blades on the structure, links 2 and 3 four steel wires from two blades
on the stage above (each blade's tip carries the two wires of its side), link 4 four
silica fibres. Each blade's stiffness is k = (2 pi f_u)^2 m / 2 (f_u its uncoupled
frequency, m the mass of the stage below it). Wires attach 1 mm above and below the
centres of mass. :func:`measure` gives forces and torques on the top mass to the
motion of all four stages.

The workbench's model of it is the built-in quad2005 with the same structural loss
(:func:`workbench_model`); wire and blade indices here map to its names by
:data:`WIRES` and :data:`BLADES`.
"""

from __future__ import annotations

import numpy as np

import idworkbench as iw
import independent_mechanics as mech
from idworkbench.data.measurement import TransferData
from independent_mechanics import DOFS, Suspension, Truth, Wire  # noqa: F401  (Suspension: for the tests, as Q.Suspension)

BODIES = ("top", "uim", "pum", "tst")
LOSS = 1e-3
E_STEEL, E_SILICA = 2.2e11, 7.0e10
D = 0.001          # flexure points above / below the centres of mass (m)
M = {"top": 22.11, "uim": 22.011, "pum": 39.6, "tst": 39.6}
R_OPTIC, T_OPTIC = 0.17, 0.2
_OPTIC = lambda m: (m * R_OPTIC ** 2 / 2, m * (R_OPTIC ** 2 / 4 + T_OPTIC ** 2 / 12),
                    m * (R_OPTIC ** 2 / 4 + T_OPTIC ** 2 / 12))

# link: (upper holder of +y / -y, lower stage, length, half-separations x, y upper,
# y lower, wire radius, Young's modulus)
LINKS = [(("blade1_py", "blade1_ny"), "top", 0.445, None, 0.25, 0.09, 540e-6, E_STEEL),
         (("blade2_py", "blade2_ny"), "uim", 0.3085, 0.003, 0.2, 0.06, 350e-6, E_STEEL),
         (("blade3_py", "blade3_ny"), "pum", 0.341, 0.003, 0.14, 0.1762, 310e-6, E_STEEL),
         (("pum", "pum"), "tst", 0.6, 0.015, 0.1712, 0.1712, 200e-6, E_SILICA)]
F_BLADE = {"blade1": (2.33, "top"), "blade2": (2.48, "uim"), "blade3": (1.78, "pum")}


def _build() -> tuple[Truth, list[str], list[str]]:
    wires, names = [], []
    z, origin = 0.0, {}
    for n, (holders, lower, length, x, y_up, y_low, radius, youngs) in enumerate(LINKS, start=1):
        top_link = n == 1
        h = np.sqrt(length ** 2 - (y_up - y_low) ** 2)
        z = (z - h - D) if top_link else (z - 2 * D - h)
        origin[lower] = (0.0, 0.0, z)
        for sx, cx in ([(0, None)] if x is None else [(1, "px"), (-1, "nx")]):
            for sy, cy in ((1, "py"), (-1, "ny")):
                holder = holders[0] if sy > 0 else holders[1]
                xx = 0.0 if x is None else sx * x
                upper_z = 0.0 if top_link else -D
                wires.append(Wire(holder, (xx, sy * y_up, upper_z), lower, (xx, sy * y_low, D), radius, youngs))
                names.append(f"wire{n}_" + "_".join(c for c in (cx, cy) if c))
    blades = {}
    holder_stage = {"blade1": "ground", "blade2": "top", "blade3": "uim"}
    for blade, (f_u, below) in F_BLADE.items():
        for side in ("py", "ny"):
            blades[f"{blade}_{side}"] = (holder_stage[blade], 0.5 * (2 * np.pi * f_u) ** 2 * M[below])
    inertia = {"top": (0.4558, 0.0712, 0.4547), "uim": (0.5174, 0.0598, 0.5205),
               "pum": _OPTIC(M["pum"]), "tst": _OPTIC(M["tst"])}
    truth = Truth(bodies=BODIES, mass=dict(M), inertia=inertia, com={b: (0.0, 0.0, 0.0) for b in BODIES},
                  axes_roll={b: 0.0 for b in BODIES}, origin=origin, wires=tuple(wires), blades=blades, loss=LOSS)
    return truth, names, list(blades)


DESIGN, WIRES, BLADES = _build()


def with_truth(**changes) -> Truth:
    return mech.changed(DESIGN, **changes)


def wires_of(link: int) -> list[int]:
    """Indices of the wires of link 1-4."""
    return [i for i, n in enumerate(WIRES) if n.startswith(f"wire{link}_")]


def workbench_model() -> iw.Model:
    """The built-in quad2005 with the truth's loss, its design frozen (the hardware)."""
    return iw.freeze_design(iw.load_model("quad2005").with_values({"parameters.phi_loss": LOSS}, recut=True))


def measure(truth: Truth, seed: int, freqs_hz=None, noise: float = 0.01,
            stages=BODIES) -> TransferData:
    """The 6 top-mass drives to the motion of ``stages`` (all four: 24 outputs), 300
    lines 0.1-20 Hz, 1 % noise above a floor at 1e-4 of each channel's peak."""
    f = np.geomspace(0.1, 20.0, 300) if freqs_hz is None else np.asarray(freqs_hz)
    outputs = [f"{b}_{d}" for b in stages for d in DOFS]
    return mech.measure(truth, seed, f, outputs, "independent quad", noise=noise)

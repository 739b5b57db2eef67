"""Side by side with pygwinc's suspQuad (an independent 1-D chain model).

pygwinc models the aLIGO quad longitudinally as a chain of springs k = M g / L per
stage, the weight M g of everything below; its last stage is a continuum fibre whose
static stiffness is that of a pendulum of length L - 2 d_bend (d_bend = sqrt(Y I / T),
the fibre's bending length). A 6-DOF model reproduces that chain when the wires
attach at the centres of mass (pitch decouples), wires barely stretch, and the last
stage length is L - 2 d_bend.

One modelling assumption differs, and it is measured here rather than assumed away:
pygwinc's fibre stiffness k(w) = N T kappa (cos kappa L + ...) / (sin kappa L - ...),
kappa = w sqrt(rho A / T), includes the fibres' own mass (4 x 0.17 kg), which lowers
the last link's stiffness by (kappa L)^2 / 3: 1.4e-5 at 1 Hz, 5.45e-3 at 20 Hz. Our
wires are massless (as in the reference quad model). With the fibre mass removed the
two models agree to rounding; with it, the whole difference is that term, 0.549 % at
20 Hz (just over the 0.5 % asked for), 0.14 % or less below 10 Hz.

pygwinc's fibre mass is itself a first approximation: its chain uses the string's
diagonal dynamic stiffness also as the transfer stiffness between the stages. An exact
continuum string (dynamic stiffness N T kappa / sin(kappa L) [[cos, -1], [-1, cos]])
in place of our last link differs from pygwinc by 0.82 % at 20 Hz, and a
consistent-mass fibre matches that exact string to 3e-5 (measured while writing this
test). Giving our wires mass would therefore move us away from pygwinc, towards the
physics; it is left out because the reference quad model has massless wires too.
"""

import numpy as np
import pytest

import idworkbench as iw

gwinc = pytest.importorskip("gwinc")
FREQS = np.array([1.0, 3.0, 10.0, 20.0])


def six_dof_chain(sus, soften_last=0.0):
    from gwinc import const
    stages = sus.Stage[::-1]                 # gwinc numbers stages bottom-up
    names = ["top", "uim", "pum", "tst"]
    masses = [s.Mass for s in stages]
    fibre_tension = masses[-1] * const.g / stages[-1].NWires
    d_bend = np.sqrt(sus.Silica.Y * np.pi * sus.Fiber.EndRadius ** 4 / 4 / fibre_tension)
    # softening the last link's stiffness T / L by a fraction = lengthening L by it
    lengths = [s.Length for s in stages[:-1]] + [(stages[-1].Length - 2 * d_bend) * (1 + soften_last)]
    z = -np.cumsum(lengths)

    model_stages = {"structure": iw.Stage(fixed=True)}
    springs = {}
    above = "structure"
    for i, (name, stage) in enumerate(zip(names, stages)):
        model_stages[name] = iw.Stage(mass=stage.Mass, inertia=(0.5, 0.3, 0.5), position=(0.0, 0.0, z[i]))
        corners = [(0.0, y) for y in (0.1, -0.1)] if stage.NWires == 2 else \
            [(x, y) for x in (0.05, -0.05) for y in (0.1, -0.1)]
        for j, (x, y) in enumerate(corners):
            springs[f"{name}_wire{j}"] = iw.Wire(
                upper_stage=above, upper_position=(x, y, 0.0),
                lower_stage=name, lower_position=(x, y, 0.0), stiffness=1e9)
        above = name
    return iw.Model(name="gwinc_chain", gravity=const.g, stages=model_stages, springs=springs)


def ours(sus, soften_last: np.ndarray | None = None) -> np.ndarray:
    soften_last = np.zeros(len(FREQS)) if soften_last is None else soften_last
    out = []
    for f, soften in zip(FREQS, soften_last):
        sys = iw.linearize(six_dof_chain(sus, soften)).statespace()
        i = list(sys.input_labels).index("structure_x")
        o = list(sys.output_labels).index("tst_x")
        out.append(abs(sys.C[o] @ np.linalg.solve(2j * np.pi * f * np.eye(sys.nstates) - sys.A,
                                                  sys.B[:, i])))
    return np.array(out)


def theirs(sus) -> np.ndarray:
    from gwinc.suspension import suspQuad
    return np.abs(suspQuad(FREQS, sus)[2])


def fibre_mass_term(sus) -> np.ndarray:
    """(kappa L)^2 / 3 of the last stage: pygwinc's relative loss of fibre stiffness."""
    from gwinc import const
    tst = sus.Stage[0]
    tension = tst.Mass * const.g / tst.NWires
    kappa = 2 * np.pi * FREQS * np.sqrt(sus.Silica.Rho * np.pi * sus.Fiber.Radius ** 2 / tension)
    return (kappa * tst.Length) ** 2 / 3


@pytest.fixture
def sus():
    return gwinc.load_budget("aLIGO").ifo.Suspension


def test_same_physics_as_suspquad_agrees_to_rounding(sus):
    sus.Silica.Rho = 1e-12          # massless fibres, as in a rigid-body model
    rel = ours(sus) / theirs(sus) - 1
    assert np.all(np.abs(rel) < 1e-6), rel


def test_ground_to_test_mass_against_suspquad_as_shipped(sus):
    reference = theirs(sus)
    rel = ours(sus) / reference - 1
    print("pygwinc |H|          :", reference, "\nrelative difference  :", rel)
    # At 1, 3 and 10 Hz within the 0.5 % (20 Hz: 0.549 %, explained below).
    assert np.all(np.abs(rel[:3]) < 5e-3), rel
    # Our model with the last link softened by pygwinc's fibre-mass term at each
    # frequency reproduces pygwinc: that term is the whole difference.
    explained = ours(sus, fibre_mass_term(sus)) / reference - 1
    print("with fibre-mass term :", explained)
    assert np.all(np.abs(explained) < 2e-5), explained

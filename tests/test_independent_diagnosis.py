"""The hidden-effect loop on data the workbench did not make.

The data come from an independent triple pendulum (tests/independent_triple.py: its
own Lagrangian, equilibrium and loss model, no idworkbench physics), with one effect
hidden in its own terms, at 1 % noise above a sensor floor. The workbench's model of
the same suspension is the nominal one. For every kind of effect the library has, the
diagnosis must name it first, plausible and significant, refitted to its true size,
and reach the chi2 the true model reaches; an effect outside the library must not be
explained by anything; the unchanged truth must be judged consistent.
"""

import numpy as np
import pytest

import idworkbench as iw
import independent_triple as T
from idworkbench.fitting.compare import compare
from idworkbench.fitting.diagnose import diagnose, fit
from idworkbench.fitting.effects import PLAUSIBLE

E = T.E_STEEL
BASE = T.DESIGN
CUT = T.mech.design_lengths(BASE)

# kind: (the truth, the effect to be named first, the true change in the model's addresses)
LIBRARY = {
    "mass": (T.with_truth(mass={**BASE.mass, "mid": 12.36}), "mass error of mid",
             {"stages.mid.mass": 12.36}),
    "inertia": (T.with_truth(inertia={**BASE.inertia, "bot": (0.10, 0.09, 0.0945)}), "inertia errors of bot",
                {"stages.bot.inertia.zz": 0.0945}),
    "com_offset": (T.with_truth(com={**BASE.com, "top": (0.002, 0.0, 0.0)}), "centre-of-mass offset of top",
                   {"stages.top.com.x": 0.002}),
    "length": (T.with_truth(lengths={i: 0.995 * CUT[i] for i in range(8, 12)}), "length error of w3_0",
               {f"springs.w3_{i}.length": 0.995 * CUT[8 + i] for i in range(4)}),
    "breakoff": (T.with_truth(lower_dz={i: 1e-3 for i in range(4, 8)}), "break-off height error of w2_0 ... (4 alike)",
                 {f"springs.w2_{i}.lower_position.z": 0.005 + 1e-3 for i in range(4)}),
    # the same, with the wires re-cut so that the stages hang at their design heights
    "breakoff_rebalanced": (T.with_truth(lower_dz={i: 1e-3 for i in range(4, 8)}, rebalanced=True),
                            "break-off height error of w2_0 ... (4 alike), stages re-balanced",
                            {**{f"springs.w2_{i}.lower_position.z": 0.005 + 1e-3 for i in range(4)},
                             **{f"springs.w2_{i}.length": "design" for i in range(4)}}),
    "stiffness": (T.with_truth(youngs={i: 0.95 * E for i in range(4)}), "stiffness error of w1_0",
                  {f"springs.w1_{i}.youngs_modulus": 0.95 * E for i in range(4)}),
    "asymmetry": (T.with_truth(youngs={9: 1.1 * E}), "asymmetry: w3_1 stiffer",
                  {"springs.w3_1.youngs_modulus": 1.1 * E}),
    "axes_tilt": (T.with_truth(axes_roll={**BASE.axes_roll, "mid": 0.035}), "tilt of the principal axes of mid",
                  {"stages.mid.inertia_axes.roll": 0.035}),
}


@pytest.fixture(scope="module")
def model():
    return T.workbench_model()


def check_named_first(model, kind, seed):
    truth, expected, changes = LIBRARY[kind]
    data = T.measure(truth, seed)
    d = diagnose(model, data)
    best = d.candidates[0]
    assert best.effect.name.startswith(expected), d
    assert ("re-balanced" in best.effect.name) == ("re-balanced" in expected), d
    assert best.significant and best.plausible, d
    # as well as the true model does, which is not perfect: the workbench damps each
    # mode viscously, the truth's wires are lossy (hysteretic), and some weak
    # cross-couplings above the floor feel the difference
    true_chi2 = compare(iw.build(iw.freeze_design(model).with_values(changes, recut=True)), data).chi2_per_point
    assert best.chi2_after <= 1.5 * max(true_chi2, 1.0), (best.chi2_after, true_chi2)
    assert d.chi2_before > 1.5, "the hidden effect must show in the data"
    return d


# the kinds the independent quad names in the default run are here in make test-slow
ON_THE_QUAD = {"mass", "inertia", "com_offset", "length"}


@pytest.mark.parametrize("kind", [pytest.param(k, marks=pytest.mark.slow) if k in ON_THE_QUAD else k
                                  for k in LIBRARY])
def test_every_kind_the_library_has_is_named_first(model, kind):
    d = check_named_first(model, kind, seed=0)
    best = d.candidates[0]
    # the fitted size is the hidden one (the first parameter carries it in each case)
    truth, _, changes = LIBRARY[kind]
    address, value = next(iter(changes.items()))
    nominal = float(iw.freeze_design(model).get(address))
    p = best.effect.parameters[[k for k, p in enumerate(best.effect.parameters)
                                if any(a == address for a, _ in p.targets)][0]]
    k = best.effect.parameters.index(p)
    expected = (value / nominal - 1) if p.relative else (value - nominal)
    assert best.theta[k] == pytest.approx(expected, rel=0.05)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2])
@pytest.mark.parametrize("kind", list(LIBRARY))
def test_the_verdicts_hold_on_other_noise_draws(model, kind, seed):
    check_named_first(model, kind, seed)


def test_an_effect_outside_the_library_is_not_explained_away(model):
    """A clamp of the top link moved 3 mm along x: no candidate moves a clamp
    sideways. Some lower chi2 a little (significantly, even), but none may claim
    to explain the residual, plausibly or not; where it is is said instead."""
    d = diagnose(model, T.measure(T.with_truth(upper_dx={0: 3e-3}), seed=0))
    assert d.best is None
    assert not any(c.chi2_after is not None and c.chi2_after < 0.5 * d.chi2_before for c in d.candidates)
    assert d.verdict.startswith("no effect in the library explains the residual")
    assert any(u.startswith("channel ") for u in d.unexplained)
    assert any(u.startswith("band ") for u in d.unexplained)


def test_the_unchanged_truth_is_consistent(model):
    d = diagnose(model, T.measure(BASE, seed=0))
    assert d.verdict.startswith("the model is consistent with the data")
    assert d.chi2_before < 1.1


def test_the_independent_model_agrees_with_the_workbench():
    """The two mechanics agree before anything is hidden: every mode to 1e-8."""
    theirs = T.Suspension(BASE).frequencies_hz()
    ours = np.sort(iw.linearize(T.workbench_model()).modes().frequency_hz)
    assert np.max(np.abs(ours / theirs - 1)) < 1e-8


def test_a_block_of_effects_updates_many_parameters_at_once(model):
    """A truth that differs in seven parameters (three masses, the top link's
    stiffness, two links' lengths and a break-off), fitted in one step as the block of
    every mass, stiffness, length and break-off effect (15 parameters, jointly, from
    the nominal; `idwb fit --kinds mass stiffness length breakoff`). Each true change is found,
    the parameters the truth does not change stay at zero within 3 sigma, and chi2
    reaches the true model's. (Two to three times these sizes:
    test_a_far_away_block_starts_from_the_modes.)"""
    truth = T.with_truth(mass={"top": 12.48, "mid": 11.64, "bot": 16.32},
                         lengths={**{i: 0.992 * CUT[i] for i in range(4, 8)},
                                  **{i: 1.006 * CUT[i] for i in range(8, 12)}},
                         lower_dz={i: 1.5e-3 for i in range(8, 12)}, youngs={i: 0.96 * E for i in range(4)})
    data = T.measure(truth, 0)
    fitted, candidates = fit(model, data, kinds=["mass", "stiffness", "length", "breakoff"])
    step = fitted.history[-1]
    assert step["chi2_before"] > 30
    assert step["chi2_after"] <= 1.5 * compare(iw.build(model), T.measure(BASE, 0)).chi2_per_point
    found = {c.effect.name: (c.theta, c.sigma) for c in candidates}
    expected = {"mass error of top": [0.04], "mass error of mid": [-0.03], "mass error of bot": [0.02],
                "stiffness error of w1_0 ... (4 alike)": [-0.04],
                "length error of w2_0 ... (4 alike)": [-0.008 * CUT[4]],
                "length error of w3_0 ... (4 alike)": [0.006 * CUT[8]],
                "break-off height error of w3_0 ... (4 alike)": [1.5e-3, 0.0]}
    assert len(found) == 12
    for name, (theta, sigma) in found.items():
        true = np.array(expected.get(name, np.zeros(len(theta))))
        assert np.all(np.abs(theta - true) <= np.maximum(0.05 * np.abs(true), 3 * sigma)), (name, theta, sigma)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_far_away_block_starts_from_the_modes(model, seed):
    """Ten parameters two to three times the sizes above (masses +10, -8, +6 %, the
    top links 10 % softer, the middle ones 2 % shorter, the bottom ones 1.5 % longer
    and broken off 3 mm lower): from the first-order start the block fit stops at chi2
    64 (from 206, 94 s); from the identified modes it falls at least 50x on each of
    three noise draws (measured 58x on draws 0 and 1, 209x to the noise on draw 2,
    42-165 s), every value within its plausible range. Not to the noise on every draw:
    the quad's far-away case (tests/test_modal_start.py) is."""
    truth = T.with_truth(mass={"top": 12.0 * 1.10, "mid": 12.0 * 0.92, "bot": 16.0 * 1.06},
                         lengths={**{i: 0.98 * CUT[i] for i in range(4, 8)},
                                  **{i: 1.015 * CUT[i] for i in range(8, 12)}},
                         lower_dz={i: 3e-3 for i in range(8, 12)}, youngs={i: 0.90 * E for i in range(4)})
    data = T.measure(truth, seed)
    fitted, candidates = fit(model, data, kinds=["mass", "stiffness", "length", "breakoff"])
    step = fitted.history[-1]
    assert step["chi2_before"] / step["chi2_after"] >= 50
    assert all(np.all(np.abs(c.theta) <= PLAUSIBLE * np.array([p.prior for p in c.effect.parameters]))
               for c in candidates)


def test_identified_modes_pair_with_the_model_at_stage_outputs(model):
    """Data whose outputs are stage motions (the harness's top_x ... bot_yaw) pair their
    identified modes with the model's through those DOFs (before, only sensors could)."""
    from idworkbench.fitting.pairing import pair_modes
    from sysid.subspace import identify, modal_parameters
    data = T.measure(BASE, 0)
    weights = np.where(np.isfinite(data.uncertainty), data.uncertainty, 1e6)
    modes = [m for m in modal_parameters(identify(data.frequency_hz, data.response, 36, uncertainty=weights))
             if 0 < m.damping_ratio < 0.05]
    pairs = [p for p in pair_modes(iw.build(model), modes, data.outputs) if p.identified_hz is not None]
    assert len(pairs) >= 5
    assert all(abs(p.frequency_error) < 1e-2 and p.mac > 0.9 for p in pairs), "\n".join(map(str, pairs))
    with pytest.raises(iw.WorkbenchError, match="'ground_x' is neither a sensor nor a stage's motion"):
        pair_modes(iw.build(model), modes, ["ground_x"])

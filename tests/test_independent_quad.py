"""The hidden-effect diagnosis on a quad the workbench did not make.

The data come from an independent quadruple pendulum (tests/independent_quad.py: the
2005 quad in mechanics of its own, blades and wire loss included; no idworkbench
physics): the 6 top-mass drives to the motion of all four stages, 300 lines 0.1-20
Hz, 1 % noise above a floor. One effect is hidden in the truth's own terms, as built
(wires cut and blades shaped for the design), at each stage: a mass +3 %, a yaw
inertia +5 %, the centre of mass 1 mm high, a link's lower break-offs 1 mm high, a
link's wires 0.5 % short, both blades of a link and one blade 3 % softer; and the two
cases named wrong on another quad (the PUM 2 % light, the top pitch inertia +6 %). The
workbench's model is the built-in quad2005 with the same loss. Each must be named
first at its true size and reach the chi2 the true model reaches, or, where the data
cannot decide, be named among the look-alikes with the measurement that separates
them. The measured channels cannot tell a break-off moved, or a wire cut short, from
a break-off moved with the stages re-balanced (only the stage heights differ), a top
blade softer as built from one re-shaped for its load (the whole chain hangs lower),
nor the test mass's centre of mass high from its break-offs low (nothing hangs below
it); a tilt of the structure, or the force on it, can.
"""

import numpy as np
import pytest

import idworkbench as iw
import independent_quad as Q
from idworkbench.fitting.compare import compare
from idworkbench.fitting.diagnose import diagnose

LINK = {"top": 1, "uim": 2, "pum": 3, "tst": 4}     # the link each stage hangs from
CUT = Q.mech.design_lengths(Q.DESIGN)


@pytest.fixture(scope="module")
def model():
    return Q.workbench_model()


def case(kind: str, stage: str, model: iw.Model):
    """(the truth, the effect to be named, the same truth in the model's addresses,
    the address whose change the named effect's size is)."""
    d, n = Q.DESIGN, LINK[stage]
    wires = Q.wires_of(n)
    group = f"{Q.WIRES[wires[0]]} ... ({len(wires)} alike)"
    if kind in ("mass", "lighter"):
        m = d.mass[stage] * (1.03 if kind == "mass" else 0.98)
        return Q.with_truth(mass={**d.mass, stage: m}), f"mass error of {stage}", {f"stages.{stage}.mass": m}
    if kind in ("inertia", "pitch"):
        i = d.inertia[stage]
        moments, axis = ((i[0], i[1], 1.05 * i[2]), "zz") if kind == "inertia" else ((i[0], 1.06 * i[1], i[2]), "yy")
        return (Q.with_truth(inertia={**d.inertia, stage: moments}), f"inertia errors of {stage}",
                {f"stages.{stage}.inertia.{axis}": moments["xyz".index(axis[0])]})
    if kind == "com":
        return (Q.with_truth(com={**d.com, stage: (0.0, 0.0, 1e-3)}), f"centre-of-mass offset of {stage}",
                {f"stages.{stage}.com.z": 1e-3})
    if kind == "breakoff":
        return (Q.with_truth(lower_dz={i: 1e-3 for i in wires}), f"break-off height error of {group}",
                {f"springs.{Q.WIRES[i]}.lower_position.z": Q.D + 1e-3 for i in wires})
    if kind == "length":
        return (Q.with_truth(lengths={i: 0.995 * CUT[i] for i in wires}), f"length error of {group}",
                {f"springs.{Q.WIRES[i]}.length": 0.995 * model.get(f"springs.{Q.WIRES[i]}.length") for i in wires})
    blades = [f"blade{n}_py", f"blade{n}_ny"][:2 if kind == "blades" else 1]
    name = (f"as-built stiffness error of {blades[0]} ... (2 alike) (tips sag)" if kind == "blades"
            else f"as-built stiffness error of {blades[0]} alone (its tip sags)")
    # as built: the same unloaded shape, so the force at the design tip position falls with k
    changes = {f"springs.{b}.{q}": 0.97 * model.get(f"springs.{b}.{q}") for b in blades for q in ("stiffness", "preload")}
    return (Q.with_truth(blade_stiffness={b: 0.97 * d.blades[b][1] for b in blades}), name, changes)


# what the data cannot tell from the hidden effect: (kind, stage) -> the look-alikes
BREAKOFF = {s: f"break-off height error of {Q.WIRES[Q.wires_of(n)[0]]} ... ({len(Q.wires_of(n))} alike)"
            for s, n in LINK.items()}
LOOK_ALIKES = {**{(k, s): {f"{b}, stages re-balanced"} for k in ("length", "breakoff") for s, b in BREAKOFF.items()},
               ("blades", "top"): {"stiffness error of blade1_py ... (2 alike)"},
               # nothing hangs below the test mass: its centre of mass low is its break-offs high
               ("com", "tst"): {BREAKOFF["tst"]}}
LOOK_ALIKES["breakoff", "tst"].add("centre-of-mass offset of tst")

# every kind at each stage, and the two that issue 29 saw named wrong on another
# independent quad: the PUM 2 % light (as a break-off) and the top mass's pitch inertia +6 %
CASES = [(k, s) for s in LINK for k in ("mass", "inertia", "com", "breakoff", "length")] + \
        [(k, s) for s in ("top", "uim", "pum") for k in ("blades", "blade")] + [("lighter", "pum"), ("pitch", "top")]


def check(model, kind, stage, seed):
    """The diagnosis of the hidden effect on one noise draw, judged as the module says."""
    truth, expected, changes = case(kind, stage, model)
    data = Q.measure(truth, seed)
    d = diagnose(model, data)
    assert d.chi2_before > 1.5, "the hidden effect must show in the data"
    named = d.candidates[0]
    if named.effect.name != expected:
        # only a known look-alike may come first, and then the hidden effect is named beside it
        assert named.effect.name in LOOK_ALIKES.get((kind, stage), ()), d
        alike = next(a for a in d.alike if a.candidate.effect.name == expected)
        # and what would separate them: a transfer function, or where the stages hang
        assert alike.output is not None or alike.stage is not None, d.verdict
        named = alike.candidate
    assert named.significant and named.plausible, d
    true_chi2 = compare(iw.build(model.with_values(changes)), data).chi2_per_point
    assert named.chi2_after <= 1.5 * max(true_chi2, 1.0), (named.chi2_after, true_chi2)
    address, value = next(iter(changes.items()))
    k = next(k for k, p in enumerate(named.effect.parameters) if any(a == address for a, _ in p.targets))
    p, nominal = named.effect.parameters[k], float(model.get(address))
    assert named.theta[k] == pytest.approx(value / nominal - 1 if p.relative else value - nominal, rel=0.05)
    return d


# the quickest of each family in the default run, every case on three draws in the slow one
@pytest.mark.parametrize("kind, stage", [("mass", "top"), ("com", "uim"), ("inertia", "tst"), ("blade", "top"),
                                         ("length", "tst")])
def test_hidden_effects_at_each_stage_are_named(model, kind, stage):
    check(model, kind, stage, seed=0)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("kind, stage", CASES)
def test_every_case_holds_on_three_noise_draws(model, kind, stage, seed):
    check(model, kind, stage, seed)


def test_the_independent_quad_agrees_with_the_workbench():
    """The two mechanics agree before anything is hidden: every mode to 1e-8, and the
    nominal model is consistent with the nominal data."""
    theirs = Q.Suspension(Q.DESIGN).frequencies_hz()
    ours = np.sort(iw.linearize(iw.load_model("quad2005")).modes().frequency_hz)
    assert np.max(np.abs(ours / theirs - 1)) < 1e-8
    assert compare(iw.build(Q.workbench_model()), Q.measure(Q.DESIGN, 0)).chi2_per_point < 1.05


@pytest.mark.slow          # 20 s: four refits of the independent quad
def test_a_refit_stuck_in_a_false_minimum_starts_again_from_the_screening(model):
    """One UIM blade 3 % soft, its refit started from +3 % without the measured modes:
    it stops in a false minimum (measured: -1.32 %, chi2 per point 637), behind the
    pair of blades (315), which the screening ranked below it. The diagnosis's restart
    (:func:`_restarted`) fits it again from each of the screening's estimates (the
    start, the modes', the plain first-order step): it reaches the truth, -3.00 %, at
    the noise, and is first again."""
    import dataclasses

    from idworkbench.fitting import diagnose as D
    truth, expected, _ = case("blade", "uim", model)
    data = Q.measure(truth, 0)
    frozen = iw.freeze_design(model)
    base = compare(iw.build(frozen), data)
    library, modes = D._library(frozen, data, False)
    pair = expected.replace("alone (its tip sags)", "... (2 alike) (tips sag)")
    effects = [next(e for e in library if e.name == name) for name in (expected, pair)]
    problem = D.Problem(frozen, data, False, modes)
    r0 = D._stacked(base.residual, data)
    screened = {e.name: (p, s) for p, e, s in D._rank(effects, [D._sensitivity((problem, e, r0)) for e in effects], r0)}
    assert screened[expected][0] < screened[pair][0]          # the screening ranks the truth first
    tasks = {e.name: (problem, e, screened[e.name][1], r0, screened[e.name][0], base, 2, ()) for e in effects}
    stuck = D._refit(dataclasses.replace(problem, modes=None), effects[0], np.array([0.03]), *tasks[expected][3:])
    both = D._refit(*tasks[pair])
    assert stuck.chi2_after > both.chi2_after > 10 and abs(stuck.theta[0] + 0.03) > 0.01, stuck.describe()
    again = D._restarted([both, stuck], tasks, None)
    assert again[0] is both and again[1].effect.name == expected and again[1].chi2_after < both.chi2_after
    assert again[1].theta[0] == pytest.approx(-0.03, rel=0.01) and again[1].chi2_after < 1.5, again[1].describe()

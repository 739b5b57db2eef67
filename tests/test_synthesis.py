"""Synthesis by LMIs: against the Riccati method and dkpy, on COMPleib, on the quad;
verification, assumptions, reduction, export and the command line."""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import control
import numpy as np
import pytest
import scipy.linalg as sla
import scipy.signal as sig

import idworkbench as iw
from idworkbench.app.cli import main
from idworkbench.controls.spec import builtin_spec, read_spec
from synthesis import hinf as hinf_lmi
from synthesis import lmi, riccati, stable
from synthesis.design import decouple, synthesize, synthesize_robust
from synthesis.errors import SynthesisError, SynthesisTimeout
from synthesis.export import discretize, read_foton, write_controller, write_foton
from synthesis.h2 import h2_output_feedback, mixed_output_feedback
from synthesis.hinf import hinf_output_feedback
from synthesis.plant import GeneralizedPlant, check_assumptions, load_plant, save_plant
from synthesis.reduce import balanced_truncation
from synthesis.state_feedback import h2_state_feedback, hinf_state_feedback
from synthesis.tuning import CERTIFICATE_MARGIN, _Loop, certify, tune
from synthesis.verify import Controller, h2_norm, hinf_norm, verify

pytestmark = pytest.mark.filterwarnings("ignore:Solution may be inaccurate")


def random_plant(n: int, seed: int, nw=3, nu=2, nz=3, ny=2) -> GeneralizedPlant:
    """A random plant that meets the Riccati assumptions (D12, D21 full rank)."""
    rng = np.random.default_rng(seed)
    a = rng.standard_normal((n, n))
    a -= (np.linalg.eigvals(a).real.max() - 0.5 * rng.standard_normal()) * np.eye(n)
    return GeneralizedPlant.from_arrays(dict(
        A=a, B1=rng.standard_normal((n, nw)), B2=rng.standard_normal((n, nu)),
        C1=rng.standard_normal((nz, n)), C2=rng.standard_normal((ny, n)),
        D12=np.vstack([np.zeros((nz - nu, nu)), np.eye(nu)]),
        D21=np.hstack([np.zeros((ny, nw - ny)), np.eye(ny)])), name=f"random{n}_{seed}")


def riccati_achieved(p: GeneralizedPlant) -> float:
    k, *_ = control.hinfsyn(p.statespace(), p.sizes[4], p.sizes[2])
    return verify(p, Controller(k.A, k.B, k.C, k.D)).hinf


# ---------------------------------------------------------------------------------------
def test_hinf_norm_against_slycot_and_a_dense_sweep():
    pytest.importorskip("slycot")
    for seed in range(5):
        p = random_plant(12, seed)
        k = hinf_output_feedback(p).controller
        from synthesis.verify import closed_loop
        cl = closed_loop(p, k)            # a stable 24-state system with a flat-ish peak
        sys = control.ss(cl.A, cl.B, cl.C, cl.D)
        ours, w = hinf_norm(sys.A, sys.B, sys.C, sys.D)
        ref = control.norm(sys, "inf")
        assert ours == pytest.approx(ref, rel=1e-6)
        f = np.logspace(-3, 3, 4000)
        n = sys.A.shape[0]
        sweep = max(np.linalg.norm(sys.C @ np.linalg.solve(1j * x * np.eye(n) - sys.A, sys.B) + sys.D, 2) for x in f)
        assert sweep <= ours * (1 + 1e-6)


def test_h2_norm_from_gramians_matches_python_control():
    p = random_plant(10, 7)
    sys = control.ss(p.A, p.B1, p.C1, 0 * p.D11)
    assert h2_norm(sys.A, sys.B, sys.C, sys.D) == pytest.approx(control.norm(sys, 2), rel=1e-8)


def check_against_riccati(n: int, seed: int) -> None:
    """The achieved norm of the LMI controller is at most 0.5 % above the Riccati
    controller's and within 0.5 % of its own bound (plants above 30 states are reduced
    first; the controller is verified on the full plant)."""
    pytest.importorskip("slycot")
    p = random_plant(n, seed)
    assert check_assumptions(p).riccati_ok
    d = synthesize(p)
    assert d.stable
    assert d.gamma_achieved <= d.gamma_bound * (1 + 1e-6)
    assert d.gamma_achieved >= d.gamma_bound * (1 - 0.005)
    assert d.gamma_achieved <= riccati_achieved(p) * 1.005


@pytest.mark.parametrize("seed", range(20))
def test_hinf_output_feedback_against_riccati(seed):
    """20 seeded plants of 4 to 20 states (the default run)."""
    check_against_riccati(4 + (seed * 16) // 19, seed)


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(20))
def test_hinf_output_feedback_against_riccati_to_40_states(seed):
    """The same on 4 to 40 states (about 6 minutes on 2 cores): pytest -m slow."""
    check_against_riccati(4 + (seed * 36) // 19, seed)


def test_the_riccati_infimum_is_the_sdp_optimum(test_data):
    """The bisection on the elimination LMIs' Riccati equations finds the optimum the
    SDP finds, or below it: the SDP sits above the infimum by its margins and
    tolerances (3e-5 on a random 10-state plant, 1.8e-4 on AC8, whose central
    controller reaches the lower value). D11 zero (AC8, random) and not zero (HE6)."""
    for p in (random_plant(10, 0), load_plant(test_data / "compleib" / "AC8.npz"),
              load_plant(test_data / "compleib" / "HE6.npz")):
        cond = lmi._condition(p)
        infimum = riccati.infimum(cond.plant)
        sdp = hinf_lmi._elimination(p, False, None)[1]
        assert sdp * (1 - 1e-3) <= infimum <= sdp * (1 + 1e-7), p.name


def test_the_central_controller_reaches_the_gamma_it_is_built_for(test_data):
    """The general central-controller formula (D11, D12' C1 and B1 D21' not zero, D12
    and D21 not normalized) on HE6 (D11 not zero) and a random plant whose channels are
    scaled 1e3 apart: the closed-loop norm is at most the gamma it is built for, and
    not below the infimum."""
    p = random_plant(8, 4)
    p = p._replace(D12=p.D12 * [1e3, 1.0], B2=p.B2 * [1e3, 1.0], C2=p.C2 * [[1e-2], [1.0]],
                   D21=p.D21 * [[1e-2], [1.0]])
    for q in (p, lmi._condition(load_plant(test_data / "compleib" / "HE6.npz")).plant):
        infimum = riccati.infimum(q)
        gamma = infimum * 1.001
        k = Controller(*riccati.controller_family(q, gamma).controller())
        v = verify(q, k)
        assert v.stable and infimum * (1 - 1e-6) <= v.hinf <= gamma * (1 + 1e-9), q.name
        assert riccati.controller_family(q, gamma / 1.002) is None     # below the infimum


def test_a_bounded_real_certificate_holds_only_above_the_norm(test_data):
    """The certificate's Lyapunov matrix satisfies the LMI (checked here again, not by
    the function that built it) 0.1 % above the loop's norm, and none exists below it."""
    p = lmi._condition(load_plant(test_data / "compleib" / "AC8.npz")).plant
    k = Controller(*riccati.controller_family(p, riccati.infimum(p) * 1.001).controller())
    a, b, c, d = lmi._closed_loop_matrices(p, k)
    norm = verify(p, k).hinf
    lyap = riccati.bounded_real_certificate(a, b, c, d, 1.001 * norm, norm)
    assert lyap is not None and np.linalg.eigvalsh(lyap).min() > 0
    assert riccati.violation(a, b, c, d, lyap, 1.001 * norm) < 0
    assert riccati.bounded_real_certificate(a, b, c, d, 0.999 * norm, norm) is None


def test_riccati_designs_where_they_certify_and_the_sdp_elsewhere(test_data):
    """A 30-state random plant is designed by the Riccati equations (0.3 s; the SDP
    took 20 s), 2e-4 above the infimum. HE6's central controller (poles from -6477 to
    -0.0014 1/s in the loop) has no Lyapunov matrix that can be checked in double
    precision; the loop's balanced minimal part (30 of 40 states: the other 10 have
    Hankel singular values below 1e-12 of the largest) has one, so HE6 takes the fast
    path too, at its reference optimum (the SDP took 5.1 s)."""
    fast = hinf_output_feedback(random_plant(30, 0))
    assert fast.method == "output feedback, elimination LMIs by their Riccati equations"
    assert fast.stable and fast.gamma_achieved <= fast.gamma_optimal * 1.0003
    he6 = load_plant(test_data / "compleib" / "HE6.npz")
    d = hinf_output_feedback(he6)
    assert d.method == "output feedback, elimination LMIs by their Riccati equations"
    assert "balanced minimal part" in d.notes[0] and d.gamma_achieved == pytest.approx(2.3875, rel=2e-3)
    # the certificate, checked here on the part it certifies, and the part's distance to the loop
    cond = lmi._condition(he6)
    family = riccati.controller_family(cond.plant, riccati.infimum(cond.plant) * (1 + lmi.RELAX / 10))
    loop = lmi._closed_loop_matrices(cond.plant, Controller(*family.controller()))
    achieved = verify(cond.plant, Controller(*family.controller())).hinf
    assert riccati.bounded_real_certificate(*loop, d.gamma_bound, achieved) is None
    minimal = riccati.minimal_part_certificate(*loop, d.gamma_bound, achieved)
    assert minimal.dropped == 10 and minimal.tail < 1e-12


def test_h2_output_feedback_matches_the_riccati_h2_controller():
    pytest.importorskip("slycot")
    for seed in range(3):
        p = random_plant(8, seed)
        d = h2_output_feedback(p)
        k = control.h2syn(p.statespace(), 2, 2)
        ref = verify(p, Controller(k.A, k.B, k.C, k.D)).h2
        assert d.stable and d.gamma_achieved == pytest.approx(ref, rel=1e-3)
        assert d.gamma_achieved <= d.gamma_bound * (1 + 1e-6)


def test_state_feedback_and_mixed():
    p = random_plant(8, 3)
    hinf = hinf_state_feedback(p)
    assert hinf.stable and hinf.gamma_achieved == pytest.approx(hinf.gamma_bound, rel=1e-3)
    h2 = h2_state_feedback(p)
    assert h2.stable and h2.gamma_achieved <= h2.gamma_bound * (1 + 1e-6)
    # full-state information can only help
    assert hinf.gamma_achieved <= hinf_output_feedback(p).gamma_achieved
    g_opt = hinf_output_feedback(p).gamma_optimal
    mixed = mixed_output_feedback(p, gamma_max=1.2 * g_opt)
    v = mixed.verification[0]
    assert mixed.stable and v.hinf <= 1.2 * g_opt * (1 + 1e-6)
    plain = h2_output_feedback(p).verification[0]
    assert v.h2 >= plain.h2 * (1 - 1e-4)         # the H-infinity bound costs H2 performance
    assert v.h2 <= mixed.gamma_bound * (1 + 1e-6)


def test_tuning_lowers_the_worst_case_and_certifies_it():
    p = random_plant(8, 3)
    rng = np.random.default_rng(1)
    plants = [p] + [p._replace(C2=p.C2 @ (np.eye(8) + 0.2 * rng.standard_normal((8, 8)))) for _ in range(2)]
    nominal = hinf_output_feedback(p).controller
    worst_nominal = max(verify(q, nominal).hinf for q in plants)
    robust = tune(plants, nominal, iterations=60)
    assert robust.stable
    assert any("certified below" in n and "on 3 of 3 plants" in n for n in robust.notes)
    assert robust.gamma_bound == pytest.approx(robust.gamma_achieved * (1 + CERTIFICATE_MARGIN))
    assert robust.gamma_achieved < worst_nominal * 0.97


def test_a_stable_controller_is_tuned_lower_and_stays_stable(test_data):
    """HE2's optimal controller has an unstable pole (2.4228); the stable design costs
    3.3599; tuned from it with stable_controller, 2.7652 (measured), still stable by
    itself. A start with unstable poles is refused."""
    p = load_plant(test_data / "compleib" / "HE2.npz")
    start = synthesize(p, stable_controller=True)
    tuned = tune([p], start.controller, iterations=60, stable_controller=True)
    assert tuned.controller.unstable_poles == 0 and tuned.stable
    assert tuned.gamma_achieved < 0.9 * start.gamma_achieved
    with pytest.raises(SynthesisError, match="unstable pole"):
        tune([p], synthesize(p).controller, stable_controller=True)


def test_tuning_gradient_is_the_norm_s_derivative():
    """The analytic gradient of a loop's H-infinity norm in the controller's matrices
    against central differences, on a plant whose peak is unique."""
    p = random_plant(6, 2)
    k = hinf_output_feedback(p, relax=0.3).controller
    loop = _Loop(lmi._closed_loop_pieces(p, k.order), p.D11)
    om = np.block([[k.A, k.B], [k.C, k.D]])
    _, grad = loop.norm_and_gradient(om)
    step = np.random.default_rng(2).standard_normal(om.shape) * 1e-5 * max(np.abs(om).max(), 1.0)
    up, _ = loop.norm_and_gradient(om + step)
    down, _ = loop.norm_and_gradient(om - step)
    assert (up - down) / 2 == pytest.approx(np.sum(grad * step), rel=1e-3)


def test_a_certificate_holds_only_where_it_is_checked():
    """An SDP's Lyapunov matrix can sit outside its own LMI, and the tuning's
    certificate is refused below the achieved norm."""
    p = random_plant(6, 2)
    # the SDP's controller: the Riccati path's central controller (gains of 800) leaves
    # the analysis SDP itself outside its LMI by 3e-8
    k = hinf_lmi._hinf_exact(p, lmi.RELAX, fast=False).controller
    problem, lyap, g = lmi._analysis(p, k, None)
    lmi._solve(problem, "analysis", p, careful=True)
    loop = lmi._closed_loop_matrices(p, k)
    assert riccati.violation(*loop, lyap.value, 1.001 * float(g.value)) <= 0
    assert riccati.violation(*loop, lyap.value, 0.9 * verify(p, k).hinf) > 0
    norm = verify(p, k).hinf
    assert certify(p, k, 1.001 * norm).holds and certify(p, k, 1.001 * norm).violation < 0
    below = certify(p, k, 0.999 * norm)
    assert not below.holds and "not below" in below.how


def test_synthesize_robust_splits_by_the_union_of_couplings():
    """Two independent parts, each with sensor cross-coupling errors in one variant:
    designed part by part, one controller for the three plants, certified on each."""
    a, b = random_plant(6, 3), random_plant(6, 4)
    keys = ("A", "B1", "B2", "C1", "C2", "D11", "D12", "D21", "D22")
    both = GeneralizedPlant.from_arrays({k: sla.block_diag(getattr(a, k), getattr(b, k)) for k in keys})
    rng = np.random.default_rng(1)
    plants = [both] + [both._replace(C2=both.C2 @ (np.eye(12) + 0.2 * _two_blocks(rng))) for _ in range(2)]
    nominal = synthesize(both).controller
    worst_nominal = max(verify(q, nominal).hinf for q in plants)
    d = synthesize_robust(plants, iterations=40)
    assert len(d.verification) == 3 and d.stable
    assert d.gamma_achieved <= d.gamma_bound * (1 + 1e-6)
    assert d.gamma_achieved <= worst_nominal * (1 + 1e-6)
    assert d.controller.order == 12 and not np.any(d.controller.A[:6, 6:])     # block diagonal


def _two_blocks(rng):
    """A sensor-mixing error that keeps the two parts apart."""
    e = np.zeros((12, 12))
    e[:6, :6], e[6:, 6:] = rng.standard_normal((6, 6)), rng.standard_normal((6, 6))
    return e


def test_assumptions_are_named():
    p = random_plant(6, 0)
    # an unstable mode that u cannot reach
    a = np.zeros((7, 7))
    a[:6, :6] = p.A
    a[6, 6] = 1.0
    bad = GeneralizedPlant.from_arrays(dict(A=a, B1=np.vstack([p.B1, np.ones((1, 3))]),
                                            B2=np.vstack([p.B2, np.zeros((1, 2))]),
                                            C1=np.hstack([p.C1, np.ones((3, 1))]),
                                            C2=np.hstack([p.C2, np.ones((2, 1))]),
                                            D12=p.D12, D21=p.D21), name="bad")
    with pytest.raises(SynthesisError, match=r"stabilizable \(A, B2\).*1\+0j"):
        hinf_output_feedback(bad)
    # D21 = 0: singular for Riccati methods, named; the LMI design still works
    singular = p._replace(D21=np.zeros_like(p.D21))
    checks = check_assumptions(singular)
    assert [a.name for a in checks.failing()] == ["D21 full row rank"]
    assert checks.lmi_ok and not checks.riccati_ok
    d = hinf_output_feedback(singular)
    assert d.stable and d.gamma_achieved <= d.gamma_bound * (1 + 1e-6)


# ---------------------------------------------------------------------------------------
COMPLEIB_REFERENCE = {"AC4": 0.5573, "AC8": 1.616, "HE5": 1.765, "HE6": 2.3875}


@pytest.mark.parametrize("name", sorted(COMPLEIB_REFERENCE))
def test_compleib_reference_gammas(test_data, name):
    p = load_plant(test_data / "compleib" / f"{name}.npz")
    d = synthesize(p)
    assert d.stable
    assert d.gamma_achieved == pytest.approx(COMPLEIB_REFERENCE[name], rel=0.005)


@pytest.mark.parametrize("name", ["AC1", "AC2", "DIS1", "REA1", "HE1"])
def test_compleib_singular_plants(test_data, name):
    """Plants with D21 = 0 (singular for Riccati methods): solved and verified."""
    p = load_plant(test_data / "compleib" / f"{name}.npz")
    assert not check_assumptions(p).riccati_ok
    d = synthesize(p)
    assert d.stable and d.gamma_achieved <= d.gamma_bound * (1 + 1e-6)


@pytest.mark.slow      # 12-13 s; test_singular_plants_that_need_the_careful_fallbacks runs singular plants by default
def test_singular_plants_near_their_optimum(test_data):
    """AC18 (measurements of 1e-2 and 5e4 beside each other) and UWV (D21 = 0, its
    infimum near zero). The central controllers of the regularized plants, by their
    Riccati equations, reach 5.428 and 9.9e-6 in 2 s each, where the exact SDP gives
    5.514 for AC18 and the SDP regularization search 0.0351 for UWV (the first
    regularization the solver got through had given 7.455 and 0.701); the SDP's
    optimum above the controller's norm is said."""
    ac18 = synthesize(load_plant(test_data / "compleib" / "AC18.npz"))
    assert ac18.stable and ac18.gamma_achieved <= 5.43
    assert any("regularized by eps" in n for n in ac18.notes)
    assert any("the solver does not resolve this singular plant's infimum" in n for n in ac18.notes)
    uwv = synthesize(load_plant(test_data / "compleib" / "UWV.npz"))
    assert uwv.stable and uwv.gamma_achieved <= 1.5e-5
    assert any("achieving" in n and "on the original plant" in n for n in uwv.notes)


def test_time_limit_names_the_step_or_keeps_the_best_controller(test_data, monkeypatch):
    """A design stopped by its time limit says where; a singular plant has a controller
    before the SDPs start (the Riccati equations of its regularized plant), kept with
    the stop in the notes; a regularization search stopped after a verified controller
    returns it, with the stop in the notes."""
    he6 = load_plant(test_data / "compleib" / "HE6.npz")
    with pytest.raises(SynthesisTimeout, match=r"HE6\[0\]: H-infinity output feedback \(Riccati equations\): "
                                               "not started, the time limit is reached"):
        synthesize(he6, time_limit=0.0)
    uwv = load_plant(test_data / "compleib" / "UWV.npz")
    secured = synthesize(uwv, time_limit=0.0)
    assert secured.stable and any("regularized by eps" in n for n in secured.notes)
    assert secured.gamma_achieved <= 1.5e-5
    assert any("the exact SDP did not finish in the time limit" in n for n in secured.notes)
    real, solved = hinf_lmi._hinf_exact, []

    def stopped_after_the_first_success(plant, relax, careful=False, deadline=None, channels=True, fast=True):
        if solved:
            raise SynthesisTimeout(f"{plant.name}: stopped at the time limit")
        d = real(plant, relax, careful, deadline, channels, fast)
        solved.append(plant.name)
        return d

    monkeypatch.setattr(hinf_lmi, "_elimination_optimum", lambda plant, deadline: None)
    monkeypatch.setattr(hinf_lmi, "_hinf_exact", stopped_after_the_first_success)
    d = hinf_lmi._regularization_search(uwv, lmi.RELAX, SynthesisError("singular"), None)
    assert solved == ["UWV_regularized"]
    assert d.stable and d.gamma_achieved <= d.gamma_bound * (1 + 1e-6)
    assert "the search stopped at the time limit" in d.notes[0]


@pytest.mark.slow
def test_je1_gets_a_verified_controller_within_the_default_time_limit(test_data):
    """COMPleib JE1 (30 states, singular: D21 = 0), whose SDPs did not finish in 1500 s:
    within the command line's default limit (600 s) a verified controller, 4.2713 from
    the regularized plant's Riccati equations, and what became of the SDP said."""
    d = synthesize(load_plant(test_data / "compleib" / "JE1.npz"), time_limit=600.0)
    assert d.stable and d.gamma_achieved <= 4.28 and d.solve_time_s < 660
    assert any("regularized by eps" in n for n in d.notes)
    print(d)


def test_channel_scaling_does_not_change_the_design():
    """Measurements and controls in units 1e4 and 1e-3 apart: the controller absorbs
    the scaling, so the achieved norm is the same."""
    p = random_plant(8, 5)
    p = p._replace(D22=np.array([[0.3, -0.2], [0.1, 0.4]]))      # the loop shift is undone once
    sy, su = np.array([1e4, 1.0]), np.array([1.0, 1e-3])
    odd = p._replace(C2=sy[:, None] * p.C2, D21=sy[:, None] * p.D21, B2=p.B2 * su, D12=p.D12 * su,
                     D22=sy[:, None] * p.D22 * su)
    a, b = hinf_output_feedback(p), hinf_output_feedback(odd)
    assert b.stable and b.gamma_achieved == pytest.approx(a.gamma_achieved, rel=2e-3)
    assert b.gamma_achieved <= b.gamma_bound * (1 + 1e-6)


def test_singular_plants_that_need_the_careful_fallbacks(test_data):
    """TF2 (an imaginary-axis zero of P21): with chordal decomposition Clarabel returns an
    optimum near 750 that no controller reaches (they achieve 5200); the retry without it
    gives a sound bound. NN3 (D12 = D21 = 0): the controller is sound only 10 % above
    the infimum, which the bound then says."""
    tf2 = synthesize(load_plant(test_data / "compleib" / "TF2.npz"))
    assert tf2.stable and tf2.gamma_achieved <= tf2.gamma_bound * (1 + 1e-6)
    assert tf2.gamma_bound > 4000 and any("chordal" in n for n in tf2.notes)
    nn3 = synthesize(load_plant(test_data / "compleib" / "NN3.npz"))
    assert nn3.stable and nn3.gamma_achieved <= nn3.gamma_bound * (1 + 1e-6)
    assert nn3.gamma_bound <= 1.1 * nn3.gamma_optimal * (1 + 1e-9)


def test_against_dkpy(test_data):
    dkpy = pytest.importorskip("dkpy")
    plants = [load_plant(test_data / "compleib" / f"{n}.npz") for n in ("HE5", "AC2", "REA1", "DIS1")]
    plants += [random_plant(6, s) for s in range(3)]
    compared = 0
    for p in plants:
        k, _, _, _ = dkpy.HinfSynLmi().synthesize(p.statespace(), p.sizes[4], p.sizes[2])
        if k is None:         # dkpy gives up on some plants that ours solves
            assert hinf_output_feedback(p).stable
            continue
        compared += 1
        theirs = verify(p, Controller(k.A, k.B, k.C, k.D)).hinf
        ours = hinf_output_feedback(p).gamma_achieved
        assert ours == pytest.approx(theirs, rel=0.005)
    assert compared >= 2


# ---------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def quad_design():
    model = iw.load_model("quad2005_control")
    spec = read_spec(builtin_spec(model.name))
    system = iw.build(model)
    plant = spec.plant(system, name=model.name)
    return system, plant, synthesize(plant)


def test_quad_hinf_controller_damps_the_suspension(quad_design):
    system, plant, d = quad_design
    assert d.stable
    assert d.gamma_achieved <= d.gamma_bound * (1 + 1e-6)
    # the lightly damped suspension (loop poles down to -1.4e-5 1/s) is designed and
    # certified by the Riccati path, not left to the SDP
    assert any("bisection on their Riccati equations" in n for n in d.notes), d.notes
    # the decoupled longitudinal-pitch part is what was designed
    assert [part.plant.sizes[0] for part in decouple(plant)] == [16]
    # closed loop with this controller: the test-mass peak at 0.44 Hz falls
    open_sys = system.closed_loop(open=list(system.loops))
    f = np.linspace(0.40, 0.48, 400)
    before = np.abs(open_sys_transfer(open_sys, "structure_x", "tst_x", f)).max()
    after = np.abs(closed_transfer(plant, d.controller, "structure_x", "tst_x", f)).max()
    assert before > 500 and after < before / 20


def open_sys_transfer(sys, i, o, f):
    from idworkbench.system.freqresp import frequency_response
    ii, oo = list(sys.input_labels).index(i), list(sys.output_labels).index(o)
    return frequency_response(sys.A, sys.B[:, [ii]], sys.C[[oo]], sys.D[[oo]][:, [ii]], f)[:, 0, 0]


def closed_transfer(plant, k, w, z, f):
    from idworkbench.system.freqresp import frequency_response
    from synthesis.verify import closed_loop
    cl = closed_loop(plant, k)
    i, o = plant.disturbances.index(w), plant.performance.index(z)
    return frequency_response(cl.A, cl.B[:, [i]], cl.C[[o]], cl.D[[o]][:, [i]], f)[:, 0, 0]


def test_robust_spec_keeps_the_nominal_banks_and_checks_the_nominal_design(quad_design, tmp_path):
    """The seed's cross-coupling error: a 20 % gain error of one face OSEM, read through
    the bank matrix of the nominal geometry, couples yaw into the L reading; a bank
    rebuilt from the erroneous geometry would hide it. The nominal controller, checked
    on the set, loses its margin there."""
    system, plant, d = quad_design
    text = builtin_spec("quad2005_control").read_text()
    path = tmp_path / "robust.toml"
    path.write_text(text + '\n[robust]\n"sensors.osem_LF.gain" = { relative = 0.2 }\n')
    spec = read_spec(path)
    model = iw.load_model("quad2005_control")
    plants = spec.plants(model)
    assert [p.name for p in plants] == ["quad2005_control", "quad2005_control sensors.osem_LF.gain = 0.8",
                                        "quad2005_control sensors.osem_LF.gain = 1.2"]
    own_banks = spec.plant(iw.build(model.with_values({"sensors.osem_LF.gain": 1.2}, recut=True)))
    assert np.abs(own_banks.C2 - plants[0].C2).max() < 1e-12
    assert np.abs(plants[2].C2 - plants[0].C2).max() > 1e-3
    checks = [verify(p, d.controller) for p in plants]
    assert checks[0].stable and checks[0].hinf == pytest.approx(d.gamma_achieved, rel=1e-6)
    assert not all(c.stable for c in checks[1:]) or max(c.hinf for c in checks) > 2 * checks[0].hinf
    for entry, match in [('{ relative = -1 }', "positive"), ('{ scale = 2 }', "relative or absolute"),
                         ('{ relative = 0.1, rebalanced = "yes" }', "true or false")]:
        bad = tmp_path / f"bad{len(match)}.toml"
        bad.write_text(text + f'\n[robust]\n"sensors.osem_LF.gain" = {entry}\n')
        with pytest.raises(iw.ModelError, match=f"{bad.name}.*robust.sensors.osem_LF.gain.*{match}"):
            read_spec(bad)
    bad = tmp_path / "address.toml"
    bad.write_text(text + '\n[robust]\n"sensors.nosuch.gain" = { relative = 0.1 }\n')
    with pytest.raises(iw.ModelError, match="address.toml.*robust.sensors.nosuch.gain"):
        read_spec(bad).plants(model)


def quad_set(tmp_path, osems=("F1", "F2", "F3", "LF", "RT"), mass=0.05):
    """The quad spec with its top OSEMs' gains and the test mass uncertain by 5 %, the
    suspension balanced for the test mass it has."""
    text = builtin_spec("quad2005_control").read_text() + "\n[robust]\n"
    text += "".join(f'"sensors.osem_{s}.gain" = {{ relative = 0.05 }}\n' for s in osems)
    text += f'"parameters.m_tst" = {{ relative = {mass}, rebalanced = true }}\n'
    path = tmp_path / "robust.toml"
    path.write_text(text)
    return read_spec(path)


def check_certificates(plants, k, gamma):
    """Every plant's certificate, its Lyapunov matrix checked here again: P > 0 and the
    bounded-real LMI at gamma negative definite."""
    from synthesis.verify import closed_loop
    for p in plants:
        c = certify(p, k, gamma)
        assert c.holds and not c.minimal, (p.name, c.how)
        cl = closed_loop(p, k)
        assert np.linalg.eigvalsh(c.lyap).min() > 0
        assert np.linalg.eigvalsh(riccati.bounded_real_lmi(cl.A, cl.B, cl.C, cl.D, c.lyap, gamma)).max() < 0


def test_the_quad_as_built_with_a_light_test_mass_has_no_pitch_stiffness(tmp_path):
    """Why the quad's test-mass uncertainty is rebalanced: 5 % light with the wires and
    blades made for the nominal mass, the PUM pitch stiffness is negative (a real pole
    near +1.7 1/s), in the workbench and in the independent quad alike; balanced for
    its mass, the suspension is stable."""
    import independent_mechanics as mech
    import independent_quad as quad
    light = quad.with_truth(mass={**quad.M, "tst": 0.95 * quad.M["tst"]})
    mass, k, _, _ = mech.Suspension(light).linear()
    k = k.real
    kc = k[:24, :24] - k[:24, 24:] @ np.linalg.solve(k[24:, 24:], k[24:, :24])
    assert sla.eigvals(kc, mass[:24, :24]).real.min() < 0
    spec = quad_set(tmp_path, osems=(), mass=0.05)
    model = iw.load_model("quad2005_control")
    as_built = dataclasses.replace(spec, robust=tuple(dataclasses.replace(c, rebalanced=False) for c in spec.robust))
    light = as_built.plants(model)
    assert np.linalg.eigvals(light[1].A).real.max() > 1.0
    assert all(np.linalg.eigvals(p.A).real.max() < 0 for p in spec.plants(model))
    # no top-mass damping holds it: a tuning started there is refused, the plant named
    from idworkbench.controls.design import classical_controller
    with pytest.raises(SynthesisError, match=r"start controller leaves .*m_tst = 37\.62 unstable"):
        synthesize_robust(light, start=classical_controller(iw.build(model), spec))


def test_quad_robust_design_is_tuned_from_its_damping_and_certified(quad_design, tmp_path):
    """The LF OSEM's gain and the test mass uncertain by 5 % (5 plants; every nominal
    design up to 300 % above its optimum destabilizes the light test mass): the tuning
    starts from the model's own velocity damping, keeps its 4 states, and certifies
    every plant. The whole set is a slow test."""
    from idworkbench.controls.design import classical_controller
    spec = quad_set(tmp_path, osems=("LF",))
    model = iw.load_model("quad2005_control")
    plants = spec.plants(model)
    classical = classical_controller(iw.build(model), spec)
    assert classical.order == 4 and all(verify(p, classical).stable for p in plants)
    worst_classical = max(verify(p, classical).hinf for p in plants)
    d = synthesize_robust(plants, start=classical, iterations=20)
    assert d.stable and d.controller.order == 4
    assert d.gamma_achieved < 0.6 * worst_classical
    assert d.gamma_bound == pytest.approx(d.gamma_achieved * (1 + CERTIFICATE_MARGIN))
    check_certificates(plants, d.controller, d.gamma_bound)


def test_the_worst_case_search_finds_what_a_dense_grid_of_the_box_finds(tmp_path):
    """The LF OSEM's gain and the test mass (rebalanced), each by 5 %, with the
    model's own velocity damping: the search (4 vertices, 5 inside, one local
    maximization) finds a plant at least as bad as the worst of a 9 x 9 grid over the
    box (the baseline), worse than the worst of the specification's 5 plants, and
    that plant is real: its own closed loop has the norm reported. No bound over the
    box is claimed."""
    from idworkbench.controls.design import classical_controller
    from idworkbench.controls.worstcase import search_worst_case
    spec = quad_set(tmp_path, osems=("LF",))
    model = iw.load_model("quad2005_control")
    box = spec.box(model)
    k = classical_controller(iw.build(model), spec)
    on_the_set = max(verify(p, k).hinf for p in spec.plants(model))
    found = search_worst_case(box, k, on_the_set, interior=5, local=1)
    print(found)
    grid = max(verify(box.plant(np.array([a, b])), k).hinf for a in np.linspace(-1, 1, 9) for b in np.linspace(-1, 1, 9))
    assert (found.vertices, found.interior, found.local) == (4, 5, 1)
    assert found.worst_found >= grid * (1 - 1e-6) and found.worst_found > on_the_set
    assert verify(box.plant(np.array(found.fractions)), k).hinf == pytest.approx(found.worst_found, rel=1e-9)
    assert found.where == box.changed(np.array(found.fractions)) and found.above > 0
    summary = found.to_dict()
    assert summary["upper_bound"] is None and "no bound holding for every plant" in summary["upper_bound_how"]


def test_the_stability_margin_is_how_far_the_box_grows_before_a_vertex_fails(tmp_path):
    """The velocity damping keeps every vertex stable to 10 x the box (the LF gain and
    the test mass +-50 %, rebalanced); as built, a test mass 5 % light has no PUM pitch
    stiffness, so the box itself fails, and the margin says where."""
    from idworkbench.controls.design import classical_controller
    from idworkbench.controls.worstcase import stability_margin
    spec = quad_set(tmp_path, osems=("LF",))
    model = iw.load_model("quad2005_control")
    k = classical_controller(iw.build(model), spec)
    margin = stability_margin(spec.box(model), k)
    assert (margin.factor, margin.failed_at, margin.vertices) == (10.0, None, 4)
    as_built = dataclasses.replace(spec, robust=tuple(dataclasses.replace(c, rebalanced=False) for c in spec.robust))
    fails = stability_margin(as_built.box(model), k)
    assert (fails.factor, fails.failed_at) == (0.0, 1.0) and "parameters.m_tst = 37.62" in fails.why
    assert str(fails).startswith("robust stability: every vertex stable up to 0 x the box; at 1 x unstable at")


@pytest.mark.slow       # several minutes: designs on 13 plants and more, of 52-state loops, and searches of the box
def test_quad_robust_design_over_its_osems_and_test_mass(quad_design, tmp_path, capsys):
    """Issue 31's set: the five L/P OSEMs' gains and the test mass, each by 5 %, 13
    plants. On them alone the design had been certified at 41.5 while 41 of the box's
    64 vertices exceeded that (issue 41). Now the box is searched after each design and
    the worst plant found joins the set: one controller, stable on every plant of the
    grown set and certified there, within 50 % of the nominal optimum and below the
    velocity damping's worst case, and the last search finds nothing 0.5 % above the
    design's worst (or the rounds ran out, and it says so). No bound over the box is
    claimed."""
    from idworkbench.controls.design import ADDED, ROUNDS, WORSE
    path = tmp_path / "robust.toml"
    quad_set(tmp_path)
    code = main(["synthesize", "quad2005_control", "--spec", str(path), "--json", "--quiet"])
    result = json.loads(capsys.readouterr().out)
    print(json.dumps({k: result[k] for k in ("gamma_achieved", "gamma_bound", "worst_case", "rounds",
                                             "robust_stability")}, indent=1))
    assert code == 0 and result["robust_error"] is None and len(result["plants"]) >= 13
    assert [p["name"].split(" ", 1)[-1] for p in result["plants"]][1:3] == \
        ["sensors.osem_F1.gain = 0.95", "sensors.osem_F1.gain = 1.05"]
    assert result["plants"][12]["name"].endswith("parameters.m_tst = 41.58 rebalanced")
    assert result["gamma_achieved"] == pytest.approx(max(p["hinf"] for p in result["plants"]))
    assert result["controller_order"] == 4 and result["controller_unstable_poles"] == 0
    assert all(p["stable"] for p in result["plants"])
    classical = next(n for n in result["notes"] if n.startswith("the model's own laws"))
    worst_classical = float(re.search(r"worst H-infinity ([0-9.]+)", classical).group(1))
    optimum = quad_design[2].gamma_optimal
    assert result["gamma_achieved"] < worst_classical and result["gamma_achieved"] < 1.5 * optimum
    n = len(result["plants"])
    assert any("certified below" in note and f"on {n} of {n} plants" in note for note in result["notes"])
    rounds, worst = result["rounds"], result["worst_case"]
    assert rounds[0]["plants"] == 13 and rounds[-1]["plants"] == n and n <= 13 + ADDED * (len(rounds) - 1)
    assert rounds[0]["worst_found_in_the_box"] > rounds[0]["worst_on_the_set"] * (1 + WORSE)   # issue 41's finding
    assert worst["vertices"] == 64 and worst["worst_found"] == rounds[-1]["worst_found_in_the_box"]
    assert len(rounds) == ROUNDS or worst["worst_found"] <= result["gamma_achieved"] * (1 + WORSE)
    assert worst["upper_bound"] is None and result["certified_over_the_box"] is False
    assert result["robust_stability"]["factor"] >= 1.0


def test_a_fixed_order_quad_controller_is_tuned_and_exported_to_foton(tmp_path, capfd):
    """--order 4: the quad's L/P controller tuned from its velocity damping (4 states),
    stable by itself, its cost against the full-order optimum in the notes, certified,
    and exported to Foton, which reads it without a message. Fewer states than the
    start has is refused with the reason."""
    foton = pytest.importorskip("foton")
    out = tmp_path / "quad4.txt"
    code = main(["synthesize", "quad2005_control", "--order", "4", "--json", "--quiet",
                 "--export", "foton", "--out", str(out)])
    result = json.loads(capfd.readouterr().out)
    assert code == 0 and result["controller_order"] == 4 and result["controller_unstable_poles"] == 0
    classical = float(re.search(r"worst H-infinity ([0-9.]+)", result["notes"][0]).group(1))
    optimum = float(re.search(r"full-order optimum ([0-9.]+)", result["notes"][1]).group(1))
    assert result["gamma_achieved"] < 0.5 * classical and result["gamma_achieved"] < 1.5 * optimum
    assert any("certified below" in n and "on 1 of 1 plants" in n for n in result["notes"])
    assert result["export"]["max_magnitude_error"] < 0.01
    assert foton.FilterFile(str(out)).valid()
    printed = capfd.readouterr()
    assert printed.out == "" and printed.err == ""
    assert main(["synthesize", "quad2005_control", "--order", "2", "--quiet"]) == 2
    assert "cannot be tuned from a start of 4" in capfd.readouterr().err


def foton_zpk(design: str, freq_hz):
    """Roots (Hz) and response of a zpk([...],[...],k,"n") string, as Foton reads it: a
    root f is the factor 1 + s / (2 pi f), s / (2 pi) at f = 0."""
    m = re.fullmatch(r'zpk\(\[(.*)\],\[(.*)\],([^,]+),"n"\)', design)
    roots = [np.array([complex(x.replace("i*", "").replace("+-", "-") + ("j" if "i*" in x else ""))
                       for x in part.split(";") if x]) for part in m.group(1, 2)]
    s = 2j * np.pi * np.asarray(freq_hz)

    def factors(r):
        return np.prod([s / (2 * np.pi) if x == 0 else 1 + s / (2 * np.pi * x) for x in r], axis=0)

    return roots[0], roots[1], float(m.group(3)) * factors(roots[0]) / factors(roots[1])


@pytest.mark.parametrize("name, stable_controller", [("AC8", False), ("HE2", True), ("quad2005_control", True)])
def test_python_foton_reads_the_export_of_a_stable_controller(test_data, tmp_path, capfd, name, stable_controller):
    """LIGO's Foton library (python-foton) reads the export of a stable controller
    (AC8's; HE2's and the quad's designed stable: the quad's unconstrained controller
    has 6 unstable poles, which Foton does not load) without a message, every filter
    valid; its sections are ours, and what its design strings give is the continuous
    element within 1 % and 1 deg up to fs / 10. The continuous element, as a comment,
    is in Foton's zpk conventions (both roots of each pair, stable roots positive)."""
    foton = pytest.importorskip("foton")
    if name.startswith("quad"):
        model = iw.load_model(name)
        plant = read_spec(builtin_spec(name)).plant(iw.build(model), name=name)
    else:
        plant = load_plant(test_data / "compleib" / f"{name}.npz")
    d = synthesize(plant, stable_controller=stable_controller)
    assert d.controller.unstable_poles == 0
    filters = discretize(d.controller)
    path = write_foton(filters, tmp_path / f"{name}.txt", prefix=name)
    capfd.readouterr()
    file = foton.FilterFile(str(path))
    assert file.valid()
    printed = capfd.readouterr()
    assert printed.out == "" and printed.err == "", printed
    text = path.read_text()
    band = np.logspace(-2, np.log10(16384 / 10), 300)
    cont = d.controller.response(band)
    for f in filters:
        module = f"{name}_{f.output}_{f.input}".upper()
        i, j = d.controller.outputs.index(f.output), d.controller.inputs.index(f.input)
        filter0 = file[module][0]
        # Foton's layout: b0 = a0 = 1 in each section, the gain on the first
        ours = np.hstack([f.sos[:, :3] / f.sos[:, [0]], f.sos[:, 3:] / f.sos[:, [3]]])
        ours[0, :3] *= np.prod(f.sos[:, 0] / f.sos[:, 3])
        assert len(f.sos) <= 10 and np.allclose(filter0.get_sos(), ours, rtol=1e-12, atol=1e-15)
        h = foton.FilterDesign(filter0.design, 16384).freqresp(band)
        assert np.abs(np.abs(h / cont[:, i, j]) - 1).max() < 0.01
        assert np.abs(np.degrees(np.angle(h / cont[:, i, j]))).max() < 1.0
        zeros, poles, hc = foton_zpk(re.search(rf"# CONTINUOUS {module} (.*)", text).group(1), band)
        assert np.all(poles.real > 0)
        for roots in (zeros, poles):
            assert np.allclose(np.sort_complex(roots), np.sort_complex(roots.conj()))
        assert np.allclose(hc, cont[:, i, j], rtol=1e-6)


def test_export_matches_the_continuous_design(quad_design, tmp_path):
    """Every element within 1 % in magnitude and 1 degree in phase up to fs / 10, also
    read back from the Foton file; JSON, .mat and .npz written, nothing overwritten."""
    _, _, d = quad_design
    filters = discretize(d.controller)
    assert len(filters) == 4
    band = np.logspace(-2, np.log10(16384 / 10), 500)
    cont = d.controller.response(band)
    path = write_foton(filters, tmp_path / "quad.txt", prefix="QUAD")
    modules = read_foton(path)
    text = path.read_text()
    assert "# SAMPLING RATE 16384" in text
    for f in filters:
        module = f"QUAD_{f.output}_{f.input}".upper()
        i, j = d.controller.outputs.index(f.output), d.controller.inputs.index(f.input)
        zeros, poles, h = foton_zpk(re.search(rf"# CONTINUOUS {module} (.*)", text).group(1), band)
        for roots in (zeros, poles):              # every complex root with its conjugate
            assert np.allclose(np.sort_complex(roots), np.sort_complex(roots.conj()))
        assert np.allclose(h, cont[:, i, j], rtol=1e-6)
        if np.any(np.abs(sig.sos2zpk(f.sos)[1]) >= 1):     # Foton loads no unstable filter: said so
            assert f"# {module}: poles outside the unit circle" in text and f"# DESIGN   {module} " not in text
        else:
            assert f"# DESIGN   {module} 0 sos(" in text
    for f in filters:
        i, j = d.controller.outputs.index(f.output), d.controller.inputs.index(f.input)
        sos = np.vstack(modules[f"QUAD_{f.output}_{f.input}".upper()])
        assert max(len(s) for s in modules[f"QUAD_{f.output}_{f.input}".upper()]) <= 10
        _, h = sig.sosfreqz(sos, worN=band, fs=16384)
        mag = np.abs(np.abs(h / cont[:, i, j]) - 1).max()
        phase = np.abs(np.degrees(np.angle(h / cont[:, i, j]))).max()
        assert mag < 0.01 and phase < 1.0
        assert mag == pytest.approx(f.max_magnitude_error, rel=0.05, abs=1e-5)   # as reported
    with pytest.raises(FileExistsError):
        write_foton(filters, path)
    for ext in ("json", "mat", "npz"):
        write_controller(d.controller, tmp_path / f"k.{ext}")
    back = json.loads((tmp_path / "k.json").read_text())
    assert np.allclose(back["A"], d.controller.A) and back["inputs"] == list(d.controller.inputs)


def test_balanced_truncation_error_bound():
    p = random_plant(20, 5)
    red = balanced_truncation(p, 12)
    full, small = p.statespace(), red.plant.statespace()
    err = full - small
    f = np.logspace(-3, 3, 2000)
    worst = max(np.linalg.norm(err(2j * np.pi * x), 2) for x in f)
    assert red.plant.sizes[0] == 12 and red.kept_unstable >= 0
    assert worst <= red.error_bound * (1 + 1e-9)


def test_plant_files_round_trip_and_bad_files(tmp_path):
    p = random_plant(5, 1)
    for ext in ("npz", "json"):
        back = load_plant(save_plant(p, tmp_path / f"p.{ext}"))
        assert np.array_equal(back.A, p.A) and back.measurements == p.measurements
    with pytest.raises(FileExistsError):
        save_plant(p, tmp_path / "p.npz")
    np.savez(tmp_path / "broken.npz", A=np.eye(3), B1=np.ones((3, 1)))
    with pytest.raises(ValueError, match=r"broken.npz: missing key\(s\) B2, C1, C2"):
        load_plant(tmp_path / "broken.npz")
    np.savez(tmp_path / "shape.npz", A=np.eye(3), B1=np.ones((3, 1)), B2=np.ones((3, 1)),
             C1=np.ones((1, 3)), C2=np.ones((1, 3)), D12=np.ones((2, 1)))
    with pytest.raises(ValueError, match="shape.npz.*D12"):
        load_plant(tmp_path / "shape.npz")


def test_spec_errors_name_file_and_key(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text('measurements = ["m0_osem_L"]\ncontrols = ["m0_drive_L"]\n'
                 '[disturbances]\nstructure_x = { gain = 1, pole_hz = [1] }\n[performance]\ntst_x = 1\n')
    with pytest.raises(iw.ModelError, match=r"s.toml at 'disturbances.structure_x': unknown weight key"):
        read_spec(f)
    f.write_text('measurements = ["m0_osem_L"]\ncontrols = ["m0_drive_L"]\n'
                 '[disturbances]\nstructure_q = 1\n[performance]\ntst_x = 1\n')
    with pytest.raises(iw.ModelError, match="no input named structure_q"):
        read_spec(f).plant(iw.build(iw.load_model("quad2005_damped")))


def strict_json(text: str):
    """JSON as a strict parser reads it: NaN and Infinity are errors."""
    def refuse(name):
        raise ValueError(f"not JSON: {name}")
    return json.loads(text, parse_constant=refuse)


def test_controller_stability_is_reported_and_json_is_strict(quad_design):
    """The quad's L/P controller has unstable poles of its own: said in the design,
    in its JSON, and on export; and an infinite H2 norm is null with its reason."""
    _, _, d = quad_design
    unstable = int(np.sum(np.linalg.eigvals(d.controller.A).real >= 0))
    record = d.to_dict()
    assert record["controller_unstable_poles"] == unstable == d.controller.unstable_poles
    assert (f"{unstable} unstable pole" in str(d)) if unstable else ("the controller itself is stable" in str(d))
    strict_json(json.dumps(record))
    if record["h2_achieved"] is None:
        assert "h2_achieved_reason" in record
    import tempfile

    from synthesis.export import export_controller
    with tempfile.TemporaryDirectory() as tmp:
        exported = export_controller(d.controller, "json", Path(tmp) / "k.json")
    assert ("warning" in exported) == (unstable > 0)


def test_a_controller_stable_already_is_kept_when_a_stable_one_is_asked(test_data):
    """COMPleib HE3 (singular): the central controller of its regularized plant is
    stable by itself (0.7993; the exact SDP's controller had an unstable pole and cost
    +0.05 % to make stable), so asking for a stable controller changes nothing."""
    p = load_plant(test_data / "compleib" / "HE3.npz")
    free = synthesize(p)
    assert free.controller.unstable_poles == 0 and free.stable
    d = synthesize(p, stable_controller=True)
    assert d.gamma_achieved == pytest.approx(free.gamma_achieved, rel=1e-9)


@pytest.mark.parametrize("name, cost", [("HE2", 0.6)])
def test_a_stable_controller_on_request_with_its_cost(test_data, name, cost):
    """COMPleib HE2: the unconstrained H-infinity controller has an unstable pole;
    asked for a stable one, the design has none, still stabilizes the plant, and says
    what it costs in gamma (measured +38.5 %)."""
    p = load_plant(test_data / "compleib" / f"{name}.npz")
    free = synthesize(p)
    assert free.controller.unstable_poles >= 1
    d = synthesize(p, stable_controller=True)
    assert d.controller.unstable_poles == 0 and d.stable
    assert np.all(np.linalg.eigvals(d.controller.A).real < 0)
    assert d.gamma_achieved <= d.gamma_bound * (1 + 1e-6)
    assert d.gamma_achieved <= (1 + cost) * free.gamma_achieved
    note = next(n for n in d.notes if "a stable controller required" in n)
    assert f"{100 * (d.gamma_achieved / free.gamma_achieved - 1):+.3g} % in gamma" in note
    assert d.to_dict()["controller_unstable_poles"] == 0


def test_the_stable_controller_search_stops_at_the_time_limit(test_data):
    """AC4's optimal controller is unstable; asked for a stable one with the time limit
    already reached, the Youla search says where it stopped."""
    import time
    ac4 = load_plant(test_data / "compleib" / "AC4.npz")
    unconstrained = hinf_output_feedback(ac4)
    assert unconstrained.controller.unstable_poles
    with pytest.raises(SynthesisTimeout, match=r"stable controller, Youla parameter at 1x\): stopped at the time limit"):
        stable.hinf_stable_output_feedback(ac4, unconstrained, deadline=time.perf_counter())


def test_a_stable_controller_that_cannot_be_found_says_so(test_data, capsys):
    """HE1 (a singular plant): no stable controller from the fixed-Lyapunov LMI up to 5x,
    said with what each bound gave; a stable controller is asked of H-infinity only."""
    path = test_data / "compleib" / "HE1.npz"
    with pytest.raises(SynthesisError, match=r"no stable controller found up to 5 times .*1x centred: infeasible"):
        synthesize(load_plant(path), stable_controller=True)
    with pytest.raises(SynthesisError, match="a stable controller is designed for H-infinity, not 'h2'"):
        synthesize(load_plant(path), "h2", stable_controller=True)
    assert main(["synthesize", str(test_data / "compleib" / "HE2.npz"), "--stable-controller", "--json",
                 "--quiet"]) == 0
    assert strict_json(capsys.readouterr().out)["controller_unstable_poles"] == 0


def test_cli_synthesize_json_and_export(tmp_path, capsys, test_data):
    out = tmp_path / "ac4.txt"
    code = main(["synthesize", str(test_data / "compleib" / "AC4.npz"), "--json",
                 "--export", "foton", "--out", str(out)])
    printed = capsys.readouterr()
    result = strict_json(printed.out)
    assert code == 0
    # each solve's progress on stderr, with its time
    assert re.search(r"idwb: AC4\[0\]: H-infinity output feedback \(Riccati equations of the elimination LMIs\) "
                     r"in [0-9.]+ s", printed.err)
    for key in ("gamma_bound", "gamma_achieved", "stable", "solve_time_s", "controller_unstable_poles"):
        assert key in result
    assert result["stable"] and result["gamma_achieved"] == pytest.approx(0.5573, rel=0.005)
    assert out.exists() and result["export"]["max_magnitude_error"] < 0.01
    assert main(["synthesize", "platform"]) == 2
    assert "needs a synthesis specification" in capsys.readouterr().err


def test_velocity_damping_helper_damps_and_reports_margins():
    from idworkbench.controls.loops import complementary_blend, velocity_damping
    system = iw.build(iw.load_model("quad2005_control"))     # lossy: every mode damped a little
    design = velocity_damping(system, "m0_osem_L", "m0_drive_L", 1.0, open=list(system.loops))
    m = design.margins
    # |L| = 1 at 1 Hz by design; the suspension's resonances above it put the last
    # crossing higher (3.5 Hz, the top-mass longitudinal mode)
    assert m.stable and m.phase_margin_deg > 20 and 1.0 <= m.unity_gain_hz < 5.0 and m.gain_margin_db > 6
    assert design.loop.gain < 0      # damping on a displacement sensor is negative feedback
    # closing it damps the top-mass longitudinal modes the model leaves undamped
    from idworkbench.system.signals import close_loops
    from synthesis.verify import spectral_abscissa
    opened = system.closed_loop(open=list(system.loops))
    closed = close_loops(opened, {"mine": design.loop})
    modes_before = np.linalg.eigvals(opened.A)
    modes_after = np.linalg.eigvals(closed.A)
    assert spectral_abscissa(closed.A) < 0
    zeta = lambda ev: (-ev.real / np.abs(ev))[(np.abs(ev) > 2 * np.pi * 0.9) & (np.abs(ev) < 2 * np.pi * 2.2)]
    assert zeta(modes_after).max() > 0.03 and zeta(modes_before).max() < 1e-3
    low, high, check = complementary_blend(0.5, order=2)
    assert check.complementarity_error < 1e-12 and check.low_at_10x < 0.05 and check.high_at_tenth < 0.05


def _norms_of_own_loop(plant, k):
    """H2 and H-infinity of the closed loop built by python-control (its LFT; the norms
    by its Lyapunov solve and SLICOT's AB13DD), not by synthesis.verify."""
    pytest.importorskip("slycot")
    n, nw, nu, nz, ny = plant.sizes
    cl = plant.statespace().lft(control.ss(k.A, k.B, k.C, k.D), nu, ny)
    assert np.all(np.linalg.eigvals(cl.A).real < 0)
    return float(control.norm(cl, p=2)), float(control.norm(cl, p="inf", tol=1e-8))


def test_h2_and_mixed_designs_of_the_quad_spec_solve(quad_design):
    """H2 and mixed H2 / H-infinity on the quad's spec (the SDP of SGC had failed in
    Clarabel on both): H2 by its Riccati equations equals SLICOT's (SB10HD through
    python-control's h2syn) to 1e-6; mixed at gamma 40, where the H2 optimum's norm
    is 41.18, stays within 40 and costs under 1 % of H2 (13.4973 against 13.4857); both
    checked on a closed loop of python-control's own."""
    _, plant, hinf = quad_design
    h2 = synthesize(plant, objective="h2")
    ours_h2, ours_hinf = _norms_of_own_loop(plant, h2.controller)
    ref = control.h2syn(plant.statespace(), plant.sizes[4], plant.sizes[2])
    ref_h2, _ = _norms_of_own_loop(plant, Controller(ref.A, ref.B, ref.C, ref.D))
    assert ours_h2 == pytest.approx(ref_h2, rel=1e-6) and ours_h2 == pytest.approx(h2.gamma_achieved, rel=1e-6)
    assert ours_hinf > 40 > hinf.gamma_achieved
    mixed = synthesize(plant, objective="mixed", gamma_max=40.0)
    mixed_h2, mixed_hinf = _norms_of_own_loop(plant, mixed.controller)
    assert mixed_hinf <= 40.0 * (1 + 1e-6) and mixed_hinf > 0.99 * 40
    assert ours_h2 <= mixed_h2 <= 1.01 * ours_h2 and mixed_h2 == pytest.approx(mixed.gamma_achieved, rel=1e-6)
    assert any("certified below the bound" in n for n in mixed.notes)

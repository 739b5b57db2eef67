"""Noise budgets and controllability / observability."""

from __future__ import annotations

import json

import numpy as np
import pytest

import idworkbench as iw
from idworkbench.analysis.budget import Budget, builtin_budget, compute_budget, read_budget_spec
from idworkbench.analysis.observability import reachability
from idworkbench.app.cli import main
from idworkbench.system.freqresp import frequency_response


@pytest.fixture(scope="module")
def quad():
    return iw.build(iw.load_model("quad2005_damped"))


def test_budget_terms_are_transfer_times_spectrum(quad):
    spec = read_budget_spec(builtin_budget("quad2005_damped"), quad)
    b = compute_budget(quad, spec)
    f = b.freq_hz
    cl = quad.closed_loop()
    i, o = list(cl.input_labels).index("structure_x"), list(cl.output_labels).index("tst_x")
    h = frequency_response(cl.A, cl.B[:, [i]], cl.C[[o]], cl.D[[o]][:, [i]], f)[:, 0, 0]
    ground = 1e-11 * np.sqrt(1 + (10.0 / f) ** 4)
    assert np.allclose(b.terms["ground"], np.abs(h) * ground, rtol=1e-9)
    # the OSEM term: each sensor's own noise model, in quadrature
    ins = [f"{n}_noise" for n in quad.sensors]
    hs = quad.response(ins, "tst_x", f)[:, 0, :]
    own = np.column_stack([quad.sensors[n].noise(f) for n in quad.sensors])
    assert np.allclose(b.terms["osem"], np.sqrt(np.sum(np.abs(hs * own) ** 2, 1)), rtol=1e-9)
    assert np.allclose(b.total, np.sqrt(sum(v ** 2 for v in b.terms.values())))
    assert b.unit == "m" and b.meets_requirement() is False
    assert b.dominant()[0][2] == "ground"      # ground motion dominates at low frequency


def test_cumulative_rms_of_a_flat_spectrum(tmp_path, quad):
    (tmp_path / "b.toml").write_text('target = "tst_x"\nband_hz = [1.0, 11.0]\npoints = 2001\n'
                                     '[sources.white]\ninputs = ["structure_x"]\nasd = 1.0\n')
    b = compute_budget(quad, read_budget_spec(tmp_path / "b.toml", quad))
    f, h = b.freq_hz, b.terms["white"]
    # independent: RMS above 1 Hz by a fine trapezoid of |H|^2
    assert b.cumulative_rms[0] == pytest.approx(np.sqrt(np.trapezoid(h ** 2, f)), rel=1e-3)
    assert b.cumulative_rms[-1] == 0 and np.all(np.diff(b.cumulative_rms) <= 0)


def test_measured_ground_spectrum_from_a_dtt_file(tmp_path, quad, test_data):
    """The floor seismometer's DTT spectrum as ground motion: its ASD, scaled from the
    file's units and integrated once (a velocity ASD to a displacement ASD)."""
    import shutil
    shutil.copy(test_data / "dtt" / "test_DTT_20_f_pts.xml", tmp_path / "floor.xml")
    (tmp_path / "b.toml").write_text('target = "tst_x"\nband_hz = [1.0, 19.0]\npoints = 200\n'
                                     '[sources.ground]\ninputs = ["structure_x"]\nfile = "floor.xml"\n'
                                     'scale = 1e-9\nintegrate = 1\n')
    b = compute_budget(quad, read_budget_spec(tmp_path / "b.toml", quad))
    text = np.loadtxt(test_data / "dtt" / "test_DTT_20_f_pts.txt")[1:]      # 1..19 Hz
    at = np.searchsorted(b.freq_hz, 5.0)
    cl = quad.closed_loop()
    i, o = list(cl.input_labels).index("structure_x"), list(cl.output_labels).index("tst_x")
    h = frequency_response(cl.A, cl.B[:, [i]], cl.C[[o]], cl.D[[o]][:, [i]], b.freq_hz[[at]])[0, 0, 0]
    asd = np.exp(np.interp(np.log(b.freq_hz[at]), np.log(text[:, 0]), np.log(1e-9 * text[:, 1] / (2 * np.pi * text[:, 0]))))
    assert b.terms["ground"][at] == pytest.approx(abs(h) * asd, rel=1e-6)
    (tmp_path / "c.toml").write_text('target = "tst_x"\n[sources.ground]\ninputs = ["structure_x"]\n'
                                     'file = "floor.xml"\nchannel = "H1:NOPE"\n')
    with pytest.raises(iw.WorkbenchError, match="floor.xml at 'channel': no spectrum of H1:NOPE"):
        read_budget_spec(tmp_path / "c.toml", quad)


def test_budget_files_round_trip_and_plot(tmp_path, quad):
    b = compute_budget(quad, read_budget_spec(builtin_budget("quad2005_damped"), quad))
    for name in ("b.h5", "b.txt"):
        back = Budget.load(b.save(tmp_path / name))
        assert back.target == "tst_x" and back.unit == "m" and list(back.terms) == list(b.terms)
        assert np.allclose(back.total, b.total, rtol=1e-12) and np.allclose(back.requirement, b.requirement)
    with pytest.raises(FileExistsError):
        b.save(tmp_path / "b.h5")
    b.plot(tmp_path / "b.png")
    assert (tmp_path / "b.png").stat().st_size > 20000


def test_budget_spec_errors(tmp_path, quad):
    f = tmp_path / "bad.toml"
    f.write_text('target = "tst_q"\n[sources.g]\ninputs = ["structure_x"]\nasd = 1.0\n')
    with pytest.raises(iw.ModelError, match="bad.toml at 'target': no output named tst_q"):
        compute_budget(quad, read_budget_spec(f, quad))
    f.write_text('target = "tst_x"\n[sources.g]\ninputs = ["structure_x"]\n')
    with pytest.raises(iw.ModelError, match="at 'sources.g': needs a spectrum"):
        read_budget_spec(f, quad)
    f.write_text('target = "tst_x"\n[sources.g]\ninputs = ["structure_x"]\nfile = "nothere.txt"\n')
    with pytest.raises(iw.ModelError, match="at 'sources.g.file': cannot read the ASD file"):
        read_budget_spec(f, quad)


def test_cli_budget_and_observability(tmp_path, capsys):
    assert main(["budget", "quad2005_damped", "--json", "--plot", str(tmp_path / "b.png")]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["target"] == "tst_x" and out["rms"] > 0 and (tmp_path / "b.png").exists()
    assert main(["observability", "stanford_platform", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["all_controllable_and_observable"] is True and len(out["modes"]) == 6


def test_reachability_platform_pbh_decisions():
    r = reachability(iw.build(iw.load_model("stanford_platform")))
    assert r.all_controllable_and_observable
    by = {m.dof: m for m in r.modes}
    # a vertical voice coil cannot turn the platform in yaw ...
    assert "vc_v1" in by["platform.yaw"].uncontrollable_from
    assert "vc_h1" not in by["platform.yaw"].uncontrollable_from
    # ... and one actuator cannot control a degenerate pair (x, y at one frequency),
    # which the six together can
    assert "vc_h1" in by["platform.x"].uncontrollable_from and by["platform.x"].controllable


def test_reachability_names_the_weak_quad_modes(quad):
    r = reachability(quad)
    problems = "\n".join(r.problems())
    assert not r.all_controllable_and_observable
    assert "mode 24 (12.47 Hz, pum.roll) is only weakly controllable" in problems
    assert "pum.roll) is only weakly observable" in problems
    assert all(m.controllable and m.observable for m in r.modes)   # weak, not rank deficient

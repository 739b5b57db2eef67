import json
import shutil
import subprocess
import sys

import pytest

from idworkbench.app.cli import main


def run(capsys, *argv):
    code = main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


def test_model_json(capsys):
    code, out, _ = run(capsys, "model", "quad2005", "--json")
    assert code == 0
    doc = json.loads(out)
    assert doc["equilibrium"]["iterations"] <= 6 and doc["equilibrium"]["max_residual"] < 1e-9
    assert len(doc["modes"]) == 24
    first = doc["modes"][0]
    assert set(first) >= {"frequency_hz", "damping_ratio", "dominant"}
    assert first["dominant"] == "tst.pitch" and abs(first["frequency_hz"] - 0.3256) < 1e-4


def test_model_table_and_signals(capsys):
    code, out, _ = run(capsys, "model", "platform")
    assert code == 0 and "platform.z" in out and "equilibrium in" in out
    code, out, _ = run(capsys, "signals", "quad2005")
    assert code == 0
    assert "structure_x" in out and "tst_pitch_force" in out and "[N m]" in out
    assert "inputs (30)" in out and "outputs (30)" in out


def test_transfer_function_json_and_plot(capsys, tmp_path):
    plot = tmp_path / "bode.png"
    code, out, _ = run(capsys, "tf", "stanford_platform", "--input", "vc_v1", "--output", "geo_v1",
                       "--freqs", "1,12.3,100", "--json", "--plot", str(plot))
    assert code == 0 and plot.stat().st_size > 10_000
    doc = json.loads(out)
    assert doc["frequency_hz"] == [1.0, 12.3, 100.0] and doc["unit"] == "V/V" and doc["closed_loop"]
    h = [complex(r, i) for r, i in zip(doc["real"], doc["imag"])]
    import idworkbench as iw
    from idworkbench.system.signals import build
    ref = build(iw.load_model("stanford_platform")).response("vc_v1", "geo_v1", [1.0, 12.3, 100.0])
    assert max(abs(a - b) / abs(b) for a, b in zip(h, ref)) < 1e-12
    code, out, _ = run(capsys, "tf", "stanford_platform", "--input", "vc_v1", "--output", "geo_v1",
                       "--freqs", "12.3", "--open", "damp_v1")
    assert code == 0 and "opened: damp_v1" in out
    code, _, err = run(capsys, "tf", "stanford_platform", "--input", "vc_v9", "--output", "geo_v1")
    assert code == 2 and "no input named 'vc_v9'" in err
    assert doc["stable"] and doc["unstable_modes_hz"] == []
    # a loop with its sign turned: the response of an unstable closed loop is said to be one
    unstable = tmp_path / "unstable.toml"
    unstable.write_text('[model]\nname = "unstable"\nextends = "stanford_platform"\n\n[parameters]\n'
                        'damping_gain = -1e6\n')
    code, out, _ = run(capsys, "tf", str(unstable), "--input", "vc_v1", "--output", "geo_v1", "--freqs", "1")
    assert code == 0 and "UNSTABLE: 12 unstable mode(s)" in out.splitlines()[0]


def test_bad_model_file_is_reported_with_its_place(capsys, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[stages.ground]\nfixed = true\n[stages.bob]\nmass = -1\ninertia = [1, 1, 1]\n')
    code, _, err = run(capsys, "model", str(bad))
    assert code == 2
    assert f"{bad}:4" in err and "stages.bob.mass" in err and "not positive" in err


def test_installed_command():
    exe = shutil.which("idwb") or str(__import__("pathlib").Path(sys.executable).with_name("idwb"))
    result = subprocess.run([exe, "model", "quad2005", "--json"], capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 0, result.stderr
    assert len(json.loads(result.stdout)["modes"]) == 24


def test_measure_compare_diagnose_fit_loop(capsys, tmp_path):
    data = tmp_path / "hidden.h5"
    code, out, _ = run(capsys, "measure", "stanford_platform", "--out", str(data), "--set",
                       "sensors.geo_v3.gain=287", "--band", "2:50", "--resolution", "0.5", "--averages", "8",
                       "--seed", "3")
    assert code == 0 and data.exists()
    stamp = data.stat().st_mtime_ns
    code, _, err = run(capsys, "measure", "stanford_platform", "--out", str(data))
    assert code == 2 and "never overwritten" in err and data.stat().st_mtime_ns == stamp

    code, out, _ = run(capsys, "compare", "stanford_platform", str(data), "--json", "--plots", str(tmp_path / "p"))
    doc = json.loads(out)
    assert doc["chi2_per_point"] > 10 and {"input", "output", "error"} <= set(doc["channels"][0])
    assert len(doc["plots"]) == 6

    code, out, _ = run(capsys, "diagnose", "stanford_platform", str(data), "--json", "--serial", "--refit", "3")
    doc = json.loads(out)
    first = doc["candidates"][0]
    assert first["effect"] == "sensor gain error of geo_v3" and first["significant"]
    assert {"effect", "parameters", "error_before", "error_after", "significant"} <= set(first)
    assert first["parameters"][0]["value"] == pytest.approx(287 / 276 - 1, rel=0.01)
    assert doc["verdict"].startswith("missing effect: sensor gain error of geo_v3")

    fitted = tmp_path / "fitted.toml"
    code, out, _ = run(capsys, "fit", "stanford_platform", str(data), "--effect", "sensor gain error of geo_v3",
                       "--out", str(fitted), "--json", "--plot", str(tmp_path / "history.png"))
    doc = json.loads(out)
    assert code == 0 and doc["step"]["chi2_after"] < 1.5 < doc["step"]["chi2_before"]
    assert (tmp_path / "history.png").stat().st_size > 5000
    code, out, _ = run(capsys, "compare", str(fitted), str(data), "--json")
    assert json.loads(out)["chi2_per_point"] < 1.5
    before = fitted.read_text()
    code, _, err = run(capsys, "fit", "stanford_platform", str(data), "--out", str(fitted), "--serial")
    assert code == 2 and "never overwritten" in err and fitted.read_text() == before
    code, _, err = run(capsys, "fit", "stanford_platform", str(data), "--effect", "gain", "--out",
                       str(tmp_path / "x.toml"))
    assert code == 2 and "matches" in err
    # the loop to the noise: one step here, the model written, the steps in the JSON
    looped = tmp_path / "looped.toml"
    code, out, _ = run(capsys, "fit", "stanford_platform", str(data), "--until-noise", "--out", str(looped),
                       "--json", "--serial")
    doc = json.loads(out)
    assert code == 0 and doc["consistent"] and doc["stopped"].startswith("at the noise") and looped.exists()
    assert [s["effects"] for s in doc["steps"]] == [["sensor gain error of geo_v3"]]
    # a time limit that has run out before the first step: no step, the reason, the model as it was
    code, out, _ = run(capsys, "fit", "stanford_platform", str(data), "--until-noise", "--time-limit", "1e-9",
                       "--out", str(tmp_path / "no_time.toml"), "--json", "--serial")
    doc = json.loads(out)
    assert code == 0 and doc["steps"] == [] and "time limit" in doc["stopped"] and not doc["consistent"]


def test_identify_from_time_series_and_from_a_measurement(capsys, tmp_path, test_data):
    daisy = test_data / "daisy" / "flexible_structure_dat.mat"
    code, out, _ = run(capsys, "identify", str(daisy), "--fs", "1024", "--inputs", "1", "2", "--outputs",
                       *[str(c) for c in range(3, 31)], "--band", "10:500", "--orders", "10:60", "--json",
                       "--plots", str(tmp_path))
    doc = json.loads(out)
    assert code == 0 and doc["order"] == 60
    physical = [m for m in doc["modes"] if m["physical"] and 200 <= m["frequency_hz"] <= 500]
    assert len(physical) >= 8 and {"frequency_hz", "damping_ratio", "physical"} <= set(physical[0])
    assert (tmp_path / "stabilization.png").stat().st_size > 10_000


def test_identify_a_simulated_measurement(capsys, tmp_path):
    data = tmp_path / "m.h5"
    assert run(capsys, "measure", "stanford_platform", "--out", str(data), "--band", "2:50", "--resolution",
               "0.25", "--averages", "10", "--closed", "--seed", "2")[0] == 0
    code, out, _ = run(capsys, "identify", str(data), "--order", "24", "--json")
    doc = json.loads(out)
    # closed loop, the platform modes are damped to zeta 0.2-0.5: beyond the 'lightly
    # damped' flag of a single order, so every identified pole counts here
    found = [m["frequency_hz"] for m in doc["modes"]]
    import idworkbench as iw
    truth = [f for f, d in zip(iw.build(iw.load_model("stanford_platform")).modes().frequency_hz,
                               iw.build(iw.load_model("stanford_platform")).modes().dominant)
             if d.startswith("platform.") and f < 50]
    # the six closed-loop suspension modes are among the identified ones
    assert all(min(abs(f - t) / t for f in found) < 0.02 for t in truth), (found, truth)


@pytest.mark.parametrize("argv", [["--help"], ["fit", "--help"], ["fit", "m", "d", "--out", "x", "--steps", "0"],
                                  ["nosuch"]])
def test_help_and_argument_errors_import_no_numerical_library(argv):
    """`idwb --help` and an argument error answer before any numerical library is
    imported (measured: 0.12 s for --help, against 3.8 s when the package imported
    everything): the commands are imported only when one runs."""
    probe = (f"import sys\nfrom idworkbench.app.cli import main\ntry:\n    main({argv!r})\nexcept SystemExit:\n    pass\n"
             "print(sorted(m for m in ('numpy', 'scipy', 'control', 'cvxpy', 'matplotlib', 'h5py') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=60)
    assert out.stdout.strip().splitlines()[-1] == "[]", out.stdout + out.stderr

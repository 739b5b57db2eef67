import json
import shutil
import subprocess
import sys

import pytest

from idworkbench.cli import main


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

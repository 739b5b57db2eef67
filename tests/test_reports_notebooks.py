"""Reports render in a real headless browser with every figure and nothing from the
network; notebooks run top to bottom and are stored without outputs."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

import idworkbench as iw
from idworkbench.analysis.budget import builtin_budget, compute_budget, read_budget_spec
from idworkbench.analysis.observability import reachability
from idworkbench.app.cli import main
from idworkbench.app.report import Report, budget_section, model_section, observability_section

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
# flags for a closed network: no background connections, every host unresolvable
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--host-resolver-rules=MAP * ~NOTFOUND"]
CHECK = ("<script>window.addEventListener('load', () => { const i = [...document.images];"
         " document.title = 'images ' + i.length + ' loaded ' +"
         " i.filter(x => x.complete && x.naturalWidth > 0).length; });</script>")


@pytest.fixture(scope="module")
def report_file(tmp_path_factory):
    quad_model = iw.load_model("quad2005_damped")
    quad = iw.build(quad_model)
    report = Report("test report")
    model_section(report, quad_model, quad, input="structure_x", output="tst_x")
    budget_section(report, compute_budget(quad, read_budget_spec(builtin_budget(quad_model.name), quad)))
    observability_section(report, reachability(quad))
    return report.write(tmp_path_factory.mktemp("report") / "report.html")


def test_report_is_self_contained(report_file):
    text = report_file.read_text()
    assert text.count("<img") == 2 and text.count("data:image/png;base64,") == 2
    # nothing refers to the network: no URL in any src, href or CSS url()
    assert not re.search(r"""(src|href)\s*=\s*["']?\s*(https?:|//)""", text)
    assert "url(" not in text and "<script" not in text and "@import" not in text


def render(page: Path, tmp: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([CHROMIUM, *FLAGS, f"--user-data-dir={tmp / 'profile'}", *args, page.as_uri()],
                          capture_output=True, text=True, timeout=120)


@pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed (make test installs it)")
def test_report_renders_in_headless_chromium(report_file, tmp_path):
    # a copy with a probe script that counts the images that decoded
    probe = tmp_path / "probe.html"
    probe.write_text(report_file.read_text().replace("</body>", CHECK + "</body>"))
    dom = render(probe, tmp_path, "--dump-dom")
    assert dom.returncode == 0, dom.stderr[-2000:]
    assert "<title>images 2 loaded 2</title>" in dom.stdout
    assert "Noise budget at tst_x" in dom.stdout and "controllable" in dom.stdout
    shot = tmp_path / "shot.png"
    done = render(report_file, tmp_path, f"--screenshot={shot}", "--window-size=1200,2000")
    assert done.returncode == 0 and shot.stat().st_size > 10000


@pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed (make test installs it)")
@pytest.mark.slow      # 24-33 s, the whole review again; its sections are checked on the review in test_reference
def test_reference_design_report_renders(tmp_path):
    """idwb report all bsc_reference: the model, the design review with its budget and
    reachability, every figure decoded in the browser."""
    out = tmp_path / "bsc.html"
    assert main(["report", "all", "bsc_reference", "--out", str(out)]) == 0
    text = out.read_text()
    images = text.count("<img")
    assert images >= 1 and "Design review of bsc_reference" in text
    probe = tmp_path / "probe.html"
    probe.write_text(text.replace("</body>", CHECK + "</body>"))
    dom = render(probe, tmp_path, "--dump-dom")
    assert dom.returncode == 0, dom.stderr[-2000:]
    assert f"<title>images {images} loaded {images}</title>" in dom.stdout
    assert "the requirement is met from 10 to 100 Hz" in dom.stdout and "phase margin" in dom.stdout


def test_cli_report(tmp_path, capsys):
    out = tmp_path / "model.html"
    assert main(["report", "model", "stanford_platform", "--out", str(out)]) == 0
    assert out.exists() and "Model stanford_platform" in out.read_text()
    assert main(["report", "model", "stanford_platform", "--out", str(out)]) == 2   # never overwritten
    assert "exists" in capsys.readouterr().err


NOTEBOOKS = ["identification", "hidden_effect"]


@pytest.mark.parametrize("name", NOTEBOOKS)
def test_notebook_is_stored_stripped(name):
    nbformat = pytest.importorskip("nbformat")
    nb = nbformat.read(ROOT / "notebooks" / f"{name}.ipynb", as_version=4)
    assert all(not c.get("outputs") and c.get("execution_count") is None for c in nb.cells if c.cell_type == "code")


# hidden_effect runs the loop to the noise on the platform (40-48 s), which the default
# run tests through the API (test_loop) and the command line (test_cli): slow
@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if n == "hidden_effect" else n
                                  for n in NOTEBOOKS])
def test_notebook_runs(name):
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    nb = nbformat.read(ROOT / "notebooks" / f"{name}.ipynb", as_version=4)
    nbclient.NotebookClient(nb, timeout=600, kernel_name="python3",
                            resources={"metadata": {"path": str(ROOT)}}).execute()
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs if o.output_type == "error"]
    assert not errors


def test_report_kinds_with_data_and_design(tmp_path):
    from idworkbench.app.report import standard_report
    from idworkbench.data.simulate import simulate_measurement
    truth = iw.build(iw.load_model("stanford_platform").with_values({"stages.platform.com.y": 0.008}, recut=True))
    data = simulate_measurement(truth, list(truth.actuators), list(truth.sensors), band_hz=(2, 50),
                                resolution_hz=0.5, averages=10, readout_noise=0.01, seed=2)
    path = data.save(tmp_path / "m.h5")
    compare = standard_report("compare", "stanford_platform", data=str(path)).html()
    assert "centre-of-mass offset of platform" in compare and compare.count("<img") >= 3
    ident = standard_report("identify", "stanford_platform", data=str(path)).html()
    assert "Stabilization diagram" in ident and "relative FRF error" in ident
    control = standard_report("control", "quad2005_control").html()
    assert "closed loop stable" in control and "max |error| (%)" in control
    with pytest.raises(iw.ModelError, match="needs a measurement"):
        standard_report("compare", "stanford_platform")

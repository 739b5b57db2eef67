"""The architecture, checked: which package may import which, no circle in the import
graph, the command line's files short, and the library policies the command line only
calls."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import idworkbench as iw

ROOT = Path(__file__).resolve().parents[1]
# The stages of the pipeline inside idworkbench, in order: each imports only from
# earlier stages (and from errors, limits, builtin and plots, which import no stage).
STAGES = {"model": 1, "physics": 2, "system": 3, "data": 4, "fitting": 5, "controls": 5, "analysis": 5, "app": 6}


def _imports(path: Path) -> list[tuple[str, int]]:
    """(absolute module, line) of every import in a file, lazy ones included."""
    package = ".".join(path.relative_to(ROOT).with_suffix("").parts[:-1])
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out += [(a.name, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = package.split(".")[: len(package.split(".")) - node.level + 1] if node.level else []
            module = ".".join(base + ([node.module] if node.module else []))
            out += [(module, node.lineno)] if node.module else [(f"{module}.{a.name}", node.lineno) for a in node.names]
    return out


def test_sysid_and_synthesis_import_nothing_from_idworkbench():
    offending = [f"{p.relative_to(ROOT)}:{line} imports {m}"
                 for lib in ("sysid", "synthesis") for p in sorted((ROOT / lib).rglob("*.py"))
                 for m, line in _imports(p) if m.split(".")[0] == "idworkbench"]
    assert offending == []
    # and at run time: importing every module of both loads no idworkbench module
    modules = [".".join(p.relative_to(ROOT).with_suffix("").parts) for lib in ("sysid", "synthesis")
               for p in sorted((ROOT / lib).glob("*.py")) if p.stem != "__init__"]
    code = (f"import sys\nfor m in {modules!r}: __import__(m)\n"
            "print([m for m in sys.modules if m.split('.')[0] == 'idworkbench'])")
    loaded = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True)
    assert loaded.stdout.strip() == "[]"


def test_every_pipeline_stage_imports_only_from_earlier_stages():
    offending = []
    for path in sorted((ROOT / "idworkbench").rglob("*.py")):
        parts = path.relative_to(ROOT / "idworkbench").parts
        own = STAGES.get(parts[0]) if len(parts) > 1 else None
        for module, line in _imports(path):
            names = module.split(".")
            if names[0] != "idworkbench" or len(names) < 2 or names[1] not in STAGES:
                continue
            if own is None and parts[0] not in ("__init__.py",):
                offending.append(f"{'/'.join(parts)}:{line}: a shared module imports the stage {names[1]}")
            elif own is not None and names[1] != parts[0] and STAGES[names[1]] >= own:
                offending.append(f"{'/'.join(parts)}:{line}: {parts[0]} imports {module}")
    assert offending == []


def test_with_values_makes_the_caller_say_design_or_hardware():
    quad = iw.load_model("quad2005")
    with pytest.raises(iw.ModelError, match="design.*built hardware.*recut=True.*freeze_design"):
        quad.with_values({"parameters.m_tst": 40.0})
    redesign = iw.linearize(quad.with_values({"parameters.m_tst": 40.0}, recut=True))
    hardware = iw.linearize(iw.freeze_design(quad).with_values({"parameters.m_tst": 40.0}))
    # re-cut wires keep the test mass at its design height; the built pendulum sags
    assert abs(redesign.equilibrium.displacement["tst"][2]) < 1e-9
    assert hardware.equilibrium.displacement["tst"][2] < -1e-3
    assert redesign.modes().frequency_hz[0] == pytest.approx(0.3255, abs=2e-4)
    assert hardware.modes().frequency_hz[0] == pytest.approx(0.3427, abs=2e-4)


def test_measure_model_changes_the_built_hardware_and_records_it():
    from idworkbench.data.simulate import measure_model
    platform = iw.load_model("stanford_platform")
    data = measure_model(platform, {"stages.platform.mass": 160.0}, inputs=["vc_v1"], outputs=["geo_v1"],
                         band_hz=(2.0, 20.0), averages=4)
    assert data.inputs == ["vc_v1"] and data.outputs == ["geo_v1"]
    assert data.metadata["set"] == {"stages.platform.mass": "160.0"}
    everything = measure_model(platform, band_hz=(2.0, 20.0), averages=2)
    assert everything.inputs == list(iw.build(platform).actuators)


def test_identify_modes_classifies_at_one_order_and_over_orders():
    from sysid.modal import identify_modes
    f = np.linspace(0.5, 20, 400)
    s = 2j * np.pi * f
    h = np.zeros((len(f), 2, 1), complex)
    for fr, zeta, shape in ((3.0, 0.01, (1.0, 0.5)), (9.0, 0.02, (0.3, -1.0))):
        w = 2 * np.pi * fr
        h += np.array(shape)[None, :, None] * (1 / (s ** 2 + 2 * zeta * w * s + w ** 2))[:, None, None]
    one = identify_modes(f, h, order=4)
    assert [round(m.frequency_hz, 3) for m, ok in zip(one.modes, one.physical) if ok] == [3.0, 9.0]
    assert one.frf_relative_error < 1e-6 and one.stabilization is None
    with pytest.raises(ValueError, match="one order has no stabilization diagram"):
        one.plot()
    over = identify_modes(f, h, orders=range(4, 11, 2))
    assert over.order == 10 and over.stabilization is not None
    physical = sorted(m.frequency_hz for m, ok in zip(over.modes, over.physical) if ok)
    np.testing.assert_allclose(physical, [3.0, 9.0], rtol=1e-6)
    record = over.to_dict()
    assert record["order"] == 10 and sum(m["physical"] for m in record["modes"]) == 2


def test_time_series_columns_are_one_based_and_required(tmp_path):
    from idworkbench.data.measurement import read_time_series
    rng = np.random.default_rng(0)
    u = rng.standard_normal(8192)
    y = 2.0 * u + 0.01 * rng.standard_normal(8192)
    path = tmp_path / "series.txt"
    np.savetxt(path, np.column_stack([y, u]))
    data = read_time_series(path, 256.0, inputs=[2], outputs=[1])
    assert data.inputs == ["col2"] and data.outputs == ["col1"]
    np.testing.assert_allclose(np.abs(data.response[:, 0, 0]), 2.0, rtol=0.01)
    with pytest.raises(iw.WorkbenchError, match="series.txt.*input and output columns"):
        read_time_series(path, 256.0, inputs=[], outputs=[1])


def test_design_controller_keeps_the_nominal_design_when_the_robust_one_fails(monkeypatch, tmp_path):
    import idworkbench.controls.design as design
    from idworkbench.controls.spec import builtin_spec, read_spec
    from synthesis.errors import SynthesisError

    def failing(plants, **options):
        raise SynthesisError("the controller step failed (test)")

    monkeypatch.setattr(design, "synthesize_robust", failing)
    path = tmp_path / "robust.toml"
    path.write_text(builtin_spec("quad2005_control").read_text()
                    + '\n[robust]\n"sensors.osem_LF.gain" = { relative = 0.05 }\n')
    result = design.design_controller(iw.load_model("quad2005_control"), read_spec(path))
    assert result.robust_error == "the controller step failed (test)" and not result.succeeded
    assert len(result.plants) == 3 and len(result.design.verification) == 3
    assert result.design.verification[0].stable
    assert "robust design failed" in result.design.notes[-1]
    record = result.to_dict()
    assert record["robust_error"] and [p["stable"] for p in record["plants"]][0]


PACKAGES = ("idworkbench", "sysid", "synthesis")


def module_imports() -> dict[str, set[str]]:
    """Each module's imports of modules of the three packages, those inside functions
    too (a circle through a deferred import is a circle of design all the same: the
    measurement had imported its readers, which import the measurement); a module
    imports its parent packages too."""
    files = {}
    for package in PACKAGES:
        for f in (ROOT / package).rglob("*.py"):
            parts = f.relative_to(ROOT).with_suffix("").parts
            files[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = f
    graph = {}
    for name, f in files.items():
        here = name.split(".") if f.name == "__init__.py" else name.split(".")[:-1]
        found = {".".join(name.split(".")[:k]) for k in range(1, name.count(".") + 1)}
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.Import):
                found |= {a.name for a in node.names}
            elif isinstance(node, ast.ImportFrom):
                module = ".".join(here[:len(here) - node.level + 1] + [node.module or ""]).strip(".") \
                    if node.level else node.module
                found |= {module} | {f"{module}.{a.name}" for a in node.names}
        graph[name] = {m for m in found if m in files and m != name}
    return graph


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan, iterative)."""
    index, low, on, stack, out, counter = {}, {}, set(), [], [], 0
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on.add(root)
        while work:
            v, children = work[-1]
            w = next(children, None)
            if w is None:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    component = []
                    while True:
                        u = stack.pop()
                        on.discard(u)
                        component.append(u)
                        if u == v:
                            break
                    if len(component) > 1:
                        out.append(sorted(component))
            elif w not in index:
                index[w] = low[w] = counter
                counter += 1
                stack.append(w)
                on.add(w)
                work.append((w, iter(sorted(graph[w]))))
            elif w in on:
                low[v] = min(low[v], index[w])
    return out


def test_no_circle_in_the_import_graph():
    graph = module_imports()
    assert len(graph) > 60 and "idworkbench.fitting.diagnose" in graph["idworkbench.fitting.loop"]
    assert circles(graph) == []


def test_the_circle_finder_finds_a_circle():
    assert circles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_no_file_of_the_command_line_passes_400_lines():
    lengths = {f.name: len(f.read_text().splitlines()) for f in (ROOT / "idworkbench" / "app").glob("*.py")}
    assert max(lengths.values()) <= 400, lengths

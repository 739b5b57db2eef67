"""Seeded mutations of every built-in model file, of text and HDF5 measurement files,
channel maps, plant files, specifications, a real DTT file, a model with measurement
chains and a blend spec: every outcome is a
success or the project's own located error, never a traceback or a hang."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent


@pytest.mark.parametrize("seed", [1, pytest.param(2, marks=pytest.mark.slow)])   # one draw by default, 9 s each
def test_mutated_inputs_give_a_result_or_a_located_error(seed):
    run = subprocess.run([sys.executable, str(HERE / "fuzz_cases.py"), str(seed), "240", "120"],
                         capture_output=True, text=True, timeout=300, cwd=HERE.parent)
    lines = [json.loads(line) for line in run.stdout.splitlines() if line.startswith("{")]
    findings = [d for d in lines if "done" not in d]
    assert run.returncode == 0, run.stderr[-2000:]
    assert findings == []
    # 240 models, 120 text files, 30 each of HDF5 files, maps, plants, budget, review and synthesis
    # specifications and DTT files, 15 models with chains, 7 blend specs
    assert lines[-1] == {"done": 592}

"""Diagnose on the quad: 12 channels x 500 frequencies, 40 or more candidates.

The damped quad (its six top-mass coils driving, two OSEMs read: 12 channels) is
"measured" with its loops closed and a hidden 2 % mass error of the UIM, from 0.3 to
20 Hz at 500 frequencies; then diagnosed with growing numbers of candidates, on the
local cores. Reports the time, how it scales with candidates, and what was found.
Goal (issue 4): under 60 s on 2 cores. Run: python benchmarks/bench_diagnose.py
"""

from __future__ import annotations

import os
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

import idworkbench as iw
from idworkbench.data.measurement import TransferData
from idworkbench.data.simulate import simulate_measurement
from idworkbench.fitting.diagnose import diagnose
from idworkbench.fitting.effects import candidate_effects


def main() -> None:
    nominal = iw.freeze_design(iw.load_model("quad2005_damped"))
    truth = nominal.with_values({"stages.uim.mass": float(nominal.get("stages.uim.mass")) * 1.02}, recut=True)
    system = iw.build(truth)
    inputs = list(system.actuators)
    outputs = ["osem_F1", "osem_LF"]
    full = simulate_measurement(system, inputs, outputs, band_hz=(0.3, 20.0), resolution_hz=0.04,
                                averages=10, readout_noise=0.01, closed=True, seed=1)
    pick = np.unique(np.linspace(0, len(full.frequency_hz) - 1, 500).astype(int))
    data = TransferData(full.frequency_hz[pick], full.response[pick], full.outputs, full.inputs,
                        full.uncertainty[pick], full.coherence[pick], full.averages)
    library = candidate_effects(nominal, data)
    print(f"{len(data.outputs) * len(data.inputs)} channels x {len(data.frequency_hz)} frequencies; "
          f"{len(library)} candidates in the library; {os.cpu_count()} cores")
    print(f"{'candidates':>10} {'time (s)':>9} {'s / candidate':>14}  best")
    with ProcessPoolExecutor(os.cpu_count()) as pool:
        pool.submit(int).result()              # workers up before the clock starts
        for n in (10, 20, 40, len(library)):
            # the hidden effect among them, the rest in library order
            chosen = [e for e in library if e.name == "mass error of uim"] + \
                     [e for e in library if e.name != "mass error of uim"][: n - 1]
            start = time.perf_counter()
            result = diagnose(nominal, data, effects=chosen, closed=True, executor=pool, refit=5)
            elapsed = time.perf_counter() - start
            best = result.candidates[0]
            print(f"{n:>10} {elapsed:>9.1f} {elapsed / n:>14.3f}  {best.describe()[:90]}")


if __name__ == "__main__":
    main()

"""Identification of suspensions the workbench did not ship, over a family of draws
(tests/suspension_family.py: quads and triples of other designs, every top-mass drive
to every stage motion, 800 lines, 1 % noise, outputs in their own units), on
log-spaced (0.2-10 Hz) and evenly spaced (0.05-10 Hz) lines, with the order chosen.

For each draw: the visible true modes with damping below 0.1 that were not found
within 0.1 %, chi2 per point over every judged channel, the median per-channel error
against the noiseless truth (channels at least 1e-3 of their output's largest), the
states, and the time; beside it the baseline, the same identification with one state
a pole (``residue_ranks=False``: the rank-one realization, with this issue's order
choice and stability fixes), in the same run.

Run: python benchmarks/bench_identify_family.py [DRAWS]   (default 20 of each spacing)
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
import suspension_family as family  # noqa: E402
from sysid.modal import identify_modes  # noqa: E402

SPACINGS = {"log": np.geomspace(0.2, 10, 800), "even": np.linspace(0.05, 10, 800)}


def one(seed: int, spacing: str, ranks: bool) -> dict:
    design = family.draw(seed)
    f = SPACINGS[spacing]
    measured = family.measure(design, f, seed=seed + 1000)
    start = time.perf_counter()
    result = identify_modes(f, measured.response, measured.uncertainty, residue_ranks=ranks)
    took = time.perf_counter() - start
    found = np.array([m.frequency_hz for m, ok in zip(result.modes, result.physical) if ok])
    visible = [ft for ft, _ in zip(*measured.modes()) if measured.visible(ft)]
    missed = sum(not (len(found) and np.min(np.abs(found / ft - 1)) < 1e-3) for ft in visible)
    peak = np.abs(measured.truth).max(axis=0)
    carried = peak >= 1e-3 * peak.max(axis=1, keepdims=True)
    error = np.abs(result.model.response(f) - measured.truth).max(axis=0) / np.where(peak > 0, peak, 1.0)
    return {"kind": design.kind, "visible": len(visible), "missed": missed, "chi2": result.verdict.chi2,
            "error": float(np.median(error[carried])), "states": result.model.order, "order": result.order,
            "unstable": int(np.sum(result.model.poles().real > 0)), "time": took}


def main() -> None:
    draws = int(sys.argv[1]) if len(sys.argv) > 1 else 20
    for spacing in SPACINGS:
        rows = {ranks: [one(seed, spacing, ranks) for seed in range(draws)] for ranks in (True, False)}
        print(f"\n{spacing}-spaced lines, {draws} draws (seeds 0-{draws - 1})")
        print(f"{'':>4} {'kind':>6} | {'missed':>6} {'chi2':>7} {'error':>7} {'states':>6} {'s':>5} | baseline: "
              f"{'missed':>6} {'chi2':>8} {'error':>7} {'unstable':>8}")
        for seed, (r, b) in enumerate(zip(rows[True], rows[False])):
            print(f"{seed:>4} {r['kind']:>6} | {r['missed']:>3}/{r['visible']:<2} {r['chi2']:>7.3g} {r['error']:>7.4f} "
                  f"{r['states']:>6} {r['time']:>5.1f} | {b['missed']:>13}/{b['visible']:<2} {b['chi2']:>8.3g} "
                  f"{b['error']:>7.4f} {b['unstable']:>8}")
        for label, rs in (("ours", rows[True]), ("baseline", rows[False])):
            chi2, error = np.array([r["chi2"] for r in rs]), np.array([r["error"] for r in rs])
            times = np.array([r["time"] for r in rs])
            complete = sum(r["missed"] == 0 for r in rs)
            print(f"  {label:>8}: every visible mode found in {complete}/{draws} draws; chi2 per point median "
                  f"{np.median(chi2):.3g}, worst {chi2.max():.3g}; median per-channel error median "
                  f"{np.median(error):.4f}, worst {error.max():.4f}; unstable models "
                  f"{sum(r['unstable'] > 0 for r in rs)}; time median {np.median(times):.1f} s, worst {times.max():.1f} s")


if __name__ == "__main__":
    main()

"""Identification speed: a 28 x 2 FRF at 1000 frequencies at order 40 (goal: under 2 s),
its refinement (goal: under 30 s), and a full stabilization diagram from order 10 to 60;
then a whole suspension (quad2005_damped, 6 top drives to 24 stage motions, 800 lines
over 0.2-10 Hz, 1 % noise) with the order chosen (goal: under 30 s) and refined (goal:
under 60 s), with one BLAS thread.

The data are the DaISy steel subframe's (shared/data/daisy), H1-estimated at 0.5 Hz
resolution over 10-510 Hz (1000 lines); without shared/ a synthetic 28 x 2 structure of
20 modes stands in. Run: python benchmarks/bench_identify.py
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from sysid.refine import refine
from sysid.subspace import identify, stabilization

DAISY = Path(__file__).resolve().parents[1] / "tests" / "data" / "daisy" / "flexible_structure_dat.mat"


def data():
    if DAISY.exists():
        import scipy.io

        from idworkbench.data.measurement import h1_estimate
        x = scipy.io.loadmat(DAISY)["flexible_structure_dat"]
        d = h1_estimate(x[None, :, :2], x[None, :, 2:], 1024.0, nperseg=2048, input_names=["u1", "u2"],
                        output_names=[f"a{i}" for i in range(28)]).select(band_hz=(10, 510))
        return "DaISy steel subframe", d.frequency_hz[:1000], d.response[:1000], d.uncertainty[:1000]
    import scipy.linalg

    from idworkbench.system.freqresp import frequency_response
    rng = np.random.default_rng(0)
    wn = 2 * np.pi * np.geomspace(20, 480, 20)
    a = scipy.linalg.block_diag(*[np.array([[-0.01 * w, w], [-w, -0.01 * w]]) for w in wn])
    f = np.linspace(10, 510, 1000)
    return "synthetic 20 modes", f, frequency_response(a, rng.normal(size=(40, 2)), rng.normal(size=(28, 40)),
                                                       np.zeros((28, 2)), f), None


def main() -> None:
    name, f, h, sigma = data()
    print(f"{name}: {h.shape[1]} x {h.shape[2]} FRF at {len(f)} frequencies")
    start = time.perf_counter()
    model = identify(f, h, 40, uncertainty=sigma)
    one = time.perf_counter() - start
    error = np.linalg.norm(model.response(f) - h) / np.linalg.norm(h)
    print(f"  order 40                   : {one:6.2f} s (goal 2 s), relative FRF error {error:.3f}")
    start = time.perf_counter()
    refined = refine(model, f, h, sigma)
    took = time.perf_counter() - start
    error = np.linalg.norm(refined.model.response(f) - h) / np.linalg.norm(h)
    print(f"  refined                    : {took:6.2f} s (goal 30 s), relative FRF error {error:.3f}"
          + ("" if refined.improved else f" ({refined.note})"))
    start = time.perf_counter()
    stab = stabilization(f, h, range(10, 61), uncertainty=sigma)
    full = time.perf_counter() - start
    print(f"  stabilization, orders 10-60: {full:6.2f} s ({len(stab.orders)} orders), "
          f"{len(stab.physical())} physical poles, {len(stab.clusters) - len(stab.physical())} spurious clusters")

    suspension()


def suspension() -> None:
    from threadpoolctl import threadpool_limits

    import idworkbench as iw
    from sysid.modal import identify_modes
    system = iw.build(iw.load_model("quad2005_damped"))
    drives = ["m0_drive_L", "m0_drive_T", "m0_drive_V", "m0_drive_R", "m0_drive_P", "m0_drive_Y"]
    motions = [f"{st}_{d}" for st in ("top", "uim", "pum", "tst") for d in ("x", "y", "z", "roll", "pitch", "yaw")]
    f = np.geomspace(0.2, 10, 800)
    h = system.response(drives, motions, f, closed=True)
    rng = np.random.default_rng(1)
    h = h * (1 + 0.01 * (rng.standard_normal(h.shape) + 1j * rng.standard_normal(h.shape)) / np.sqrt(2))
    sigma = np.full(h.shape, 0.01)
    print("quad2005_damped: 24 x 6 FRF at 800 frequencies, 1 % noise, one BLAS thread")
    with threadpool_limits(limits=1, user_api="blas"):
        for refined in (False, True):
            start = time.perf_counter()
            result = identify_modes(f, h, sigma, refine=refined)
            took = time.perf_counter() - start
            print(f"  {'order chosen and refined' if refined else 'order chosen':25}: {took:6.2f} s (goal "
                  f"{60 if refined else 30} s), order {result.order}, {sum(result.physical)} physical modes, "
                  f"per-channel error median {result.channel_errors.median_error:.4f}"
                  + (f"; {'refined' if result.refined else 'refinement not kept'}" if refined else ""))


if __name__ == "__main__":
    main()

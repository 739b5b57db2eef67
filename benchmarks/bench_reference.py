"""The reference design's figures: building it, and its closed-loop frequency response
against python-control's in the same run.

bsc_reference (the double active stage with the quad hung from it, every loop closed:
300+ states) is loaded, equilibrated and linearized; then the full MIMO closed loop at
2000 frequencies (0.01-1000 Hz), and the few-channel responses the review computes
(the global loop's plant at 20000 frequencies, the budget's sources at the test mass),
each against python-control, with the per-channel error of both against LU solves
refined in extended precision at 200 of the frequencies.
Run: python benchmarks/bench_reference.py
"""

from __future__ import annotations

import time

import control
import numpy as np

import idworkbench as iw
from idworkbench.system.freqresp import _direct, frequency_response


def timed(function, repeat: int = 3):
    best, value = np.inf, None
    for _ in range(repeat):
        start = time.perf_counter()
        value = function()
        best = min(best, time.perf_counter() - start)
    return best, value


def per_channel(h: np.ndarray, ref: np.ndarray) -> float:
    scale = np.max(np.abs(ref), axis=0)
    kept = scale > 1e-12 * scale.max()
    return float(np.max(np.max(np.abs(h - ref), axis=0)[kept] / scale[kept]))


def compare(name: str, a, b, c, d, f: np.ndarray) -> None:
    ours_s, (h, info) = timed(lambda: frequency_response(a, b, c, d, f, report=True), repeat=1)
    sys = control.ss(a, b, c, d)
    theirs_s, resp = timed(lambda: sys.frequency_response(2 * np.pi * f), repeat=1)
    theirs = np.transpose(np.asarray(resp.complex).reshape(c.shape[0], b.shape[1], len(f)), (2, 0, 1))
    idx = np.linspace(0, len(f) - 1, 200).astype(int)
    ref = _direct(a, b, c, d, 2j * np.pi * f[idx], extended=True)
    print(f"{name:46s} {a.shape[0]:4d} {c.shape[0]:4d}x{b.shape[1]:<4d} {len(f):6d} | ours {ours_s:7.2f} s "
          f"({info.method}) {per_channel(h[idx], ref):8.1e} | control {theirs_s:7.2f} s "
          f"{per_channel(theirs[idx], ref):8.1e} | {theirs_s / ours_s:5.2f}x")


def main() -> None:
    load_s, model = timed(lambda: iw.load_model("bsc_reference"))
    lin_s, mech = timed(lambda: iw.linearize(model))
    build_s, system = timed(lambda: iw.build(model))
    print(f"bsc_reference: load {load_s:.3f} s, equilibrium + linearization {lin_s:.3f} s, "
          f"build (sensors, actuators, loops) {build_s:.3f} s; {mech.equilibrium.iterations} Newton iterations")
    cl = system.closed_loop()
    print(f"closed loop: {cl.nstates} states, {cl.ninputs} inputs, {cl.noutputs} outputs\n")
    print(f"{'response':46s} {'n':>4s} {'p x m':>9s} {'freqs':>6s} | ours (time, method, error per channel) "
          f"| python-control | speed-up")
    a, b, c, d = (np.asarray(x) for x in (cl.A, cl.B, cl.C, cl.D))
    ins, outs = list(cl.input_labels), list(cl.output_labels)
    compare("full MIMO closed loop", a, b, c, d, np.logspace(-2, 3, 2000))
    plant = system.closed_loop(open=["global_tst", "global_pum", "global_uim"])
    cols = [list(plant.input_labels).index(x) for x in ("quad_l3_coil", "quad_l2_coil", "quad_l1_coil")]
    row = [list(plant.output_labels).index("tm_length")]
    compare("global loop plant (3 drives -> tm_length)", plant.A, plant.B[:, cols], plant.C[row],
            plant.D[row][:, cols], np.logspace(-3, 3, 20000))
    noise = [ins.index(n) for n in ins if n.endswith("_noise") or n.startswith("ground_")]
    o = [outs.index("quad_tst_x")]
    compare("budget sources -> quad_tst_x", a, b[:, noise], c[o], d[o][:, noise], np.logspace(-1, 2, 400))


if __name__ == "__main__":
    main()

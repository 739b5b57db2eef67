"""Fast MIMO frequency response against python-control, measured in the same run.

The issue's case: 100 states, 47 inputs, 55 outputs, 2000 frequencies (python-control's
frequency_response took 30 s for that on the machine the issue was written on). Reports
both times, their ratio, and the accuracy of each against direct LU solves.
Run: python benchmarks/bench_freqresp.py [--repeat N]
"""

from __future__ import annotations

import argparse
import time

import control
import numpy as np
import scipy.linalg

from idworkbench.system.freqresp import frequency_response


def structure_like(n_states: int, n_in: int, n_out: int, seed: int = 0):
    """Lightly damped modes from 0.1 to 300 Hz in a random, well-conditioned basis."""
    rng = np.random.default_rng(seed)
    n_modes = n_states // 2
    wn = 2 * np.pi * np.logspace(-1, np.log10(300), n_modes)
    zeta = rng.uniform(1e-3, 0.05, n_modes)
    a = scipy.linalg.block_diag(*[np.array([[-z * w, w], [-w, -z * w]]) for w, z in zip(wn, zeta)])
    q, _ = np.linalg.qr(rng.normal(size=(n_states, n_states)))
    return q @ a @ q.T, rng.normal(size=(n_states, n_in)), rng.normal(size=(n_out, n_states)), \
        rng.normal(size=(n_out, n_in))


def main(repeat: int = 3) -> None:
    a, b, c, d = structure_like(100, 47, 55)
    freqs = np.logspace(-2, 3, 2000)
    sys = control.ss(a, b, c, d)

    def best(fn):
        times = []
        for _ in range(repeat):
            start = time.perf_counter()
            out = fn()
            times.append(time.perf_counter() - start)
        return min(times), out

    t_ours, (h, info) = best(lambda: frequency_response(a, b, c, d, freqs, report=True))
    t_pc, resp = best(lambda: control.frequency_response(sys, 2 * np.pi * freqs))
    h_pc = np.moveaxis(resp.complex, -1, 0)           # python-control: (out, in, freq)

    sample = np.linspace(0, len(freqs) - 1, 50).astype(int)
    eye = np.eye(len(a))
    ref = np.stack([c @ np.linalg.solve(2j * np.pi * freqs[k] * eye - a, b) + d for k in sample])

    def err(x):
        return float(np.max(np.linalg.norm(x[sample] - ref, axis=(1, 2)) / np.linalg.norm(ref, axis=(1, 2))))

    print("100 states, 47 inputs, 55 outputs, 2000 frequencies (best of %d)" % repeat)
    print(f"  idworkbench.frequency_response : {t_ours:8.3f} s  method {info.method}, "
          f"max relative error {err(h):.1e} (50 direct solves)")
    print(f"  control.frequency_response     : {t_pc:8.3f} s  max relative error {err(h_pc):.1e}")
    print(f"  ratio                          : {t_pc / t_ours:8.1f} x faster (goal: 50 x)")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeat", type=int, default=3)
    main(parser.parse_args().repeat)

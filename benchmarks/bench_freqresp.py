"""MIMO frequency response against python-control on the models users have, in one run.

The set: the built-in damped quad with every signal, open and closed loop; the quad
with damping loops on all four stages (quad2005_local: 102 states, eigenvector
condition 1.8e6), with every signal and from its drives to its motions and readouts
(the shape of a production quad model); the double active stage closed loop (Jordan chains of identical
filters); and, for comparison only, a random well-conditioned 100-state structure (the
easy case: it says nothing about suspensions). Each at 2000 frequencies, 0.01-1000 Hz.
Accuracy against refined direct LU solves (method 'direct') at every one of them: per channel (relative to the
channel's largest value, for every channel above 1e-12 of the largest channel) and
element-wise (relative to each element's own magnitude).
Ours shares the frequencies among as many threads as BLAS has (two on the CI machine),
so it is timed that way and in one thread; python-control (slycot's TB05AD, one
frequency at a time) gets the same BLAS threads. Each time is the least of --repeat runs.
Run: python benchmarks/bench_freqresp.py [--repeat N]
"""

from __future__ import annotations

import argparse
import time

import control
import numpy as np
import scipy.linalg
from threadpoolctl import threadpool_limits

import idworkbench as iw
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


def drives_to_motions(sys):
    """The closed loop from its drives (ground, stage forces, coil drives) to its
    motions and readouts (stages, force on the ground, every OSEM signal): 48 x 63,
    near the shape of a production quad model (issue 14's: 47 inputs, 55 outputs),
    without the noise inputs and loop drives that "every signal" adds."""
    drives = [i for i, n in enumerate(sys.input_labels)
              if n.startswith("structure_") or n.endswith("_force") or ("coil" in n and not n.endswith("_noise"))]
    motions = [i for i, n in enumerate(sys.output_labels)
               if n.startswith(("top_", "uim_", "pum_", "tst_", "structure_")) or "osem" in n]
    return sys[motions, drives]


def models():
    quad = iw.build(iw.load_model("quad2005_damped"))
    double = iw.build(iw.load_model("double_stage"))
    local = iw.build(iw.load_model("quad2005_local")).closed_loop()
    for name, sys in (("quad2005_damped, open loop", quad.open_loop),
                      ("quad2005_damped, closed loop", quad.closed_loop()),
                      ("quad2005_local, closed loop", local),
                      ("quad2005_local, drives to motions", drives_to_motions(local)),
                      ("double_stage, closed loop", double.closed_loop())):
        yield name, (np.asarray(sys.A), np.asarray(sys.B), np.asarray(sys.C), np.asarray(sys.D))
    yield "random 100 states (easy)", structure_like(100, 47, 55)


def errors(h: np.ndarray, ref: np.ndarray) -> tuple[float, float]:
    """(worst per-channel error, worst element-wise error) against the reference."""
    scale = np.max(np.abs(ref), axis=0)                          # (out, in): each channel's largest
    kept = scale > 1e-12 * scale.max()
    per_channel = np.max(np.abs(h - ref), axis=0)[kept] / scale[kept]
    with np.errstate(divide="ignore", invalid="ignore"):
        element = np.abs(h - ref) / np.abs(ref)
    element = element[:, kept][np.abs(ref[:, kept]) > 0]
    return float(per_channel.max()), float(element.max())


def main(repeat: int = 7) -> None:
    freqs = np.logspace(-2, 3, 2000)
    print(f"{'model':34} {'n':>4} {'in':>3} {'out':>3}  {'ours (s)':>8} {'threads':>7} {'1 thread':>8} "
          f"{'method':>6} {'channel':>8} {'element':>8}  {'control (s)':>11} {'channel':>8} {'element':>8}"
          f"  {'control / ours':>14} {'(1 thread)':>10}")
    for name, (a, b, c, d) in models():
        def best(fn):
            """The least of ``repeat`` timings (each run allocates its own answer)."""
            times, out = [], None
            for _ in range(repeat):
                start = time.perf_counter()
                out = fn()
                times.append(time.perf_counter() - start)
            return min(times), out
        t_ours, (h, info) = best(lambda: frequency_response(a, b, c, d, freqs, report=True))
        with threadpool_limits(limits=1, user_api="blas"):
            t_one, _ = best(lambda: frequency_response(a, b, c, d, freqs))
        sys = control.ss(a, b, c, d)
        t_pc, resp = best(lambda: control.frequency_response(sys, 2 * np.pi * freqs))
        h_pc = np.moveaxis(resp.complex, -1, 0)
        ref = frequency_response(a, b, c, d, freqs, method="direct")
        ours, theirs = errors(h, ref), errors(h_pc, ref)
        print(f"{name:34} {a.shape[0]:4d} {b.shape[1]:3d} {c.shape[0]:3d}  {t_ours:8.3f} {info.threads:7d} "
              f"{t_one:8.3f} {info.method:>6} {ours[0]:8.1e} {ours[1]:8.1e}  {t_pc:11.3f} {theirs[0]:8.1e} "
              f"{theirs[1]:8.1e}  {t_pc / t_ours:14.1f} {t_pc / t_one:10.1f}")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeat", type=int, default=7)
    main(parser.parse_args().repeat)

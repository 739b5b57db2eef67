"""Synthesis against plant size: LMI state feedback and output feedback (ours), dkpy's
HinfSynLmi and the Riccati method (slycot through python-control) on the same random
plants in the same run. Achieved closed-loop norms are recomputed independently.

    python benchmarks/bench_synthesis.py [SIZES ...]      (default 4 10 20 30 40)
"""

from __future__ import annotations

import resource
import sys
import time
import warnings

import control
import numpy as np

from synthesis.lmi import hinf_output_feedback, hinf_state_feedback
from synthesis.plant import GeneralizedPlant
from synthesis.verify import Controller, verify


def random_plant(n: int, seed: int) -> GeneralizedPlant:
    rng = np.random.default_rng(seed)
    a = rng.standard_normal((n, n))
    a -= (np.linalg.eigvals(a).real.max() - 0.5 * rng.standard_normal()) * np.eye(n)
    return GeneralizedPlant.from_arrays(dict(
        A=a, B1=rng.standard_normal((n, 3)), B2=rng.standard_normal((n, 2)),
        C1=rng.standard_normal((3, n)), C2=rng.standard_normal((2, n)),
        D12=np.vstack([np.zeros((1, 2)), np.eye(2)]), D21=np.hstack([np.zeros((2, 1)), np.eye(2)])))


def timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def main() -> None:
    warnings.simplefilter("ignore")
    sizes = [int(s) for s in sys.argv[1:]] or [4, 10, 20, 30, 40]
    print(f"{'n':>4} {'SF s':>7} {'OF s':>7} {'OF achieved':>12} {'Riccati ach':>12} {'ratio':>8} "
          f"{'Ric s':>7} {'dkpy ach':>10} {'dkpy s':>8} {'dkpy/ours':>9} {'max RSS GB':>10}")
    for n in sizes:
        p = random_plant(n, n)
        _, t_sf = timed(lambda: hinf_state_feedback(p))
        ours, t_of = timed(lambda: hinf_output_feedback(p))
        (k, *_), t_ric = timed(lambda: control.hinfsyn(p.statespace(), 2, 2))
        ric = verify(p, Controller(k.A, k.B, k.C, k.D)).hinf
        try:
            import dkpy
            (kd, *_), t_dk = timed(lambda: dkpy.HinfSynLmi().synthesize(p.statespace(), 2, 2))
            dk = verify(p, Controller(kd.A, kd.B, kd.C, kd.D)).hinf if kd is not None else float("nan")
        except ImportError:
            dk, t_dk = float("nan"), float("nan")
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6
        print(f"{n:>4} {t_sf:>7.2f} {t_of:>7.2f} {ours.gamma_achieved:>12.6g} {ric:>12.6g} "
              f"{ours.gamma_achieved / ric:>8.5f} {t_ric:>7.2f} {dk:>10.6g} {t_dk:>8.2f} {t_dk / t_of:>9.2f} {rss:>10.2f}",
              flush=True)


if __name__ == "__main__":
    main()

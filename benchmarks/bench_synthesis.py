"""Synthesis against plant size: LMI state feedback and output feedback (ours, full
order and through :func:`synthesis.design.synthesize`, which reduces plants above 30
states and verifies on the full plant), dkpy's HinfSynLmi and the Riccati method
(slycot through python-control), on the same plants in the same run: random plants
of the given sizes, and COMPleib plants that meet the Riccati assumptions.

    python benchmarks/bench_synthesis.py [--limit SECONDS] [--full-max N] [SIZES ...] [COMPLEIB_NAME ...]

(default sizes 10 20 30 40 50 and COMPleib EB4 HE6 JE3 AC14 EB5, limit 600 s per
method and plant, full-order output feedback up to 40 states). Every method runs in
a child process of its own, in one thread (BLAS through threadpoolctl, Clarabel's
own threads too), so that the times compare methods and not thread pools, its time
limit can be enforced and its peak memory measured. Achieved closed-loop norms are
recomputed independently (Hamiltonian method) on the full plant; "vs Riccati" is the
achieved norm over the Riccati controller's achieved norm.
"""

from __future__ import annotations

import multiprocessing as mp
import resource
import sys
import time
import warnings
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from synthesis.plant import GeneralizedPlant, load_plant
from synthesis.verify import Controller, verify


def random_plant(n: int, seed: int) -> GeneralizedPlant:
    rng = np.random.default_rng(seed)
    a = rng.standard_normal((n, n))
    a -= (np.linalg.eigvals(a).real.max() - 0.5 * rng.standard_normal()) * np.eye(n)
    return GeneralizedPlant.from_arrays(dict(
        A=a, B1=rng.standard_normal((n, 3)), B2=rng.standard_normal((n, 2)),
        C1=rng.standard_normal((3, n)), C2=rng.standard_normal((2, n)),
        D12=np.vstack([np.zeros((1, 2)), np.eye(2)]), D21=np.hstack([np.zeros((2, 1)), np.eye(2)])))


def _state_feedback(p):
    from synthesis.state_feedback import hinf_state_feedback
    d = hinf_state_feedback(p)
    return d.gamma_achieved, ""


def _output_feedback(p):
    from synthesis.hinf import hinf_output_feedback
    d = hinf_output_feedback(p)
    return d.gamma_achieved, f"bound {d.gamma_bound:.6g}"


def _design(p):
    from synthesis.design import synthesize
    d = synthesize(p)
    reduced = [n.split(";")[0].split(": ", 1)[1] for n in d.notes if "balanced truncation" in n]
    return d.gamma_achieved, f"bound {d.gamma_bound:.6g}" + (f"; {reduced[0]}" if reduced else "")


def _riccati(p):
    import control
    k, *_ = control.hinfsyn(p.statespace(), p.sizes[4], p.sizes[2])
    return verify(p, Controller(k.A, k.B, k.C, k.D)).hinf, ""


def _dkpy(p):
    import dkpy
    k, *_ = dkpy.HinfSynLmi().synthesize(p.statespace(), p.sizes[4], p.sizes[2])
    if k is None:
        return float("nan"), "no controller returned"
    return verify(p, Controller(k.A, k.B, k.C, k.D)).hinf, ""


METHODS = {"LMI state feedback": _state_feedback, "LMI output feedback, full order": _output_feedback,
           "LMI output feedback, synthesize": _design, "Riccati (slycot)": _riccati,
           "dkpy HinfSynLmi": _dkpy}


COMPLEIB = Path(__file__).resolve().parents[1] / "tests" / "data" / "compleib"


def plant_named(name: str) -> GeneralizedPlant:
    """A random plant of that many states, or a COMPleib plant by name."""
    return random_plant(int(name), int(name)) if name.isdigit() else load_plant(COMPLEIB / f"{name}.npz")


def _child(method: str, name: str, queue) -> None:
    from synthesis import lmi
    warnings.simplefilter("ignore")
    lmi.SOLVER["max_threads"] = 1
    p = plant_named(name)
    t0 = time.perf_counter()
    try:
        with threadpool_limits(1):
            achieved, note = METHODS[method](p)
    except Exception as err:      # a peer's failure is a result of the benchmark
        achieved, note = float("nan"), f"failed: {type(err).__name__}: {str(err)[:120]}"
    queue.put((time.perf_counter() - t0, achieved, note,
               resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6))


def run(method: str, name: str, limit: float):
    """(seconds, achieved norm, note, peak RSS GB) of one method on one plant."""
    queue = mp.get_context("fork").Queue()
    proc = mp.get_context("fork").Process(target=_child, args=(method, name, queue))
    t0 = time.perf_counter()
    proc.start()
    proc.join(limit)
    if proc.is_alive():
        proc.kill()
        proc.join()
        return time.perf_counter() - t0, float("nan"), f"stopped at the {limit:g} s limit", float("nan")
    if queue.empty():         # -9 with no limit reached: the kernel's out-of-memory killer, as a rule
        return time.perf_counter() - t0, float("nan"), f"died (exit code {proc.exitcode})", float("nan")
    return queue.get()


def main() -> None:
    args = sys.argv[1:]
    opts = {"--limit": 600.0, "--full-max": 40}
    for key in list(opts):
        if key in args:
            k = args.index(key)
            opts[key] = type(opts[key])(args[k + 1])
            del args[k:k + 2]
    names = args or ["10", "20", "30", "40", "50", "EB4", "HE6", "JE3", "AC14", "EB5"]
    print(f"{'plant':>5}  {'method':<33} {'time s':>8} {'achieved':>11} {'vs Riccati':>10} "
          f"{'peak GB':>8}  notes")
    for name in names:
        n = plant_named(name).sizes[0]
        rows = {}
        for method in METHODS:
            if method.endswith("full order") and n > opts["--full-max"]:
                continue
            if method.endswith("synthesize") and n <= 30:
                continue          # the same as the full-order design
            rows[method] = run(method, name, opts["--limit"])
        ric = rows["Riccati (slycot)"][1]
        ours = rows.get("LMI output feedback, full order", rows.get("LMI output feedback, synthesize"))
        for method, (t, ach, note, rss) in rows.items():
            if method == "dkpy HinfSynLmi" and ours is not None:
                note = (note + "; " if note else "") + f"time / ours {t / ours[0]:.2f}"
            print(f"{name:>5}  {method:<33} {t:>8.2f} {ach:>11.7g} {ach / ric:>10.5f} {rss:>8.2f}  {note}",
                  flush=True)


if __name__ == "__main__":
    main()

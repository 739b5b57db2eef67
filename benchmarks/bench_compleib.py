"""COMPleib: every plant solved (H-infinity output feedback, verified on the full
plant) or given its reason; the README's reference gammas compared.

    python benchmarks/bench_compleib.py [../shared/data/compleib] [--limit SECONDS] [NAME ...]

(--limit is synthesize's time limit: each solve is bounded by what is left of it.)

Prints one line per plant: sizes, the LMI optimum, the certified bound, the achieved
closed-loop norm recomputed by the Hamiltonian method, stability and time."""

from __future__ import annotations

import sys
import time
import warnings
from pathlib import Path

from synthesis.design import synthesize
from synthesis.errors import SynthesisError
from synthesis.plant import check_assumptions, load_plant

REFERENCE = {"AC4": 0.5573, "AC8": 1.616, "HE5": 1.765, "HE6": 2.3875}
DISCRETE = {"AC5"}       # the README: AC5's data is discrete-time


def main() -> None:
    warnings.simplefilter("ignore")
    args = sys.argv[1:]
    limit = None
    if "--limit" in args:
        k = args.index("--limit")
        limit = float(args[k + 1])
        del args[k:k + 2]
    folder = Path(args.pop(0)) if args and Path(args[0]).is_dir() else \
        Path(__file__).resolve().parents[1] / "tests" / "data" / "compleib"
    files = sorted(folder.glob("*.npz"), key=lambda f: (len(f.stem), f.stem))
    if args:
        files = [f for f in files if f.stem in args]
    certified = stabilized = 0
    print(f"{'plant':<7} {'n':>4} {'nw':>3} {'nu':>3} {'nz':>3} {'ny':>3} {'optimum':>11} {'bound':>11} "
          f"{'achieved':>11} {'stable':>6} {'time s':>7}  notes")
    for f in files:
        p = load_plant(f)
        n, nw, nu, nz, ny = p.sizes
        head = f"{f.stem:<7} {n:>4} {nw:>3} {nu:>3} {nz:>3} {ny:>3}"
        if f.stem in DISCRETE:
            print(f"{head} {'':>11} {'':>11} {'':>11} {'':>6} {'':>7}  not solved: a discrete-time plant")
            continue
        t0 = time.perf_counter()
        try:
            d = synthesize(p, time_limit=limit)
        except (SynthesisError, ArithmeticError, ValueError) as err:
            print(f"{head} {'':>11} {'':>11} {'':>11} {'':>6} {time.perf_counter() - t0:>7.1f}  not solved: {err}")
            continue
        ref = REFERENCE.get(f.stem)
        note = f"reference {ref}: {100 * (d.gamma_achieved / ref - 1):+.3f} %" if ref else ""
        riccati = "Riccati assumptions hold" if check_assumptions(p).riccati_ok else "singular for Riccati"
        # a reduced plant's bound is not a certificate for the full plant: count apart
        certified += d.stable and d.gamma_achieved <= d.gamma_bound * (1 + 1e-6)
        stabilized += d.stable and d.gamma_achieved > d.gamma_bound * (1 + 1e-6)
        print(f"{head} {d.gamma_optimal:>11.5g} {d.gamma_bound:>11.5g} {d.gamma_achieved:>11.5g} "
              f"{str(d.stable):>6} {d.solve_time_s:>7.1f}  {riccati}; {note} {'; '.join(d.notes)}", flush=True)
    print(f"\n{certified} of {len(files)} plants solved with a stabilizing controller within its bound, "
          f"{stabilized} more stabilized by a reduced design that exceeds the reduced plant's bound")


if __name__ == "__main__":
    main()

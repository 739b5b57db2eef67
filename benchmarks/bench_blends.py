"""Blend design against KAGRA's kontrol (1.0.0b1), in the same run: the time of each
design and what it achieves in its own objective (ours judged by our norm, kontrol's
filters judged by the same), on the noise models of tests/test_blends.py; then the
designs kontrol has no method for (three sensors, a weight on the blended noise, a
sensor correction with tilt) with their best baseline (a classical pair, a nesting,
a sensor alone), and building the reference design's corrected model.

    python benchmarks/bench_blends.py

kontrol's H-infinity synthesis is called only without weights: with a frequency
weight its call did not return in 600 s (tests/test_blends.py).
"""

from __future__ import annotations

import time
import warnings

import control

from idworkbench.model.filters import Filter
from idworkbench.model.modelfile import load_model
from idworkbench.system.blends import _band_pass, _norm, _rms, optimal_blend, sensor_correction
from idworkbench.system.signals import build

POS = Filter(1e-10)
GEO = Filter(1e-8, (1.0, 1.0), (0.01, 0.01))
T240 = Filter(1e-9, (0.1, 0.1), (0.002, 0.002))
GEO_HF = Filter(1e-8, (3.0, 3.0), (0.01, 0.01))
T240_HF = Filter(1e-9, (0.1, 0.1, 1.0), (0.002, 0.002, 100.0))
FLAT = Filter(1e10, (0.004, 0.004, 1.0), (0.06, 0.06, 4.0))
GROUND = Filter(3e-7, (), (1.0, 1.0), (), ((0.15, 2.0),))
SEISMOMETER = Filter(1e-6, (0.03, 0.03), (0.001, 0.001))
TILT = Filter(1e-10)
BAND = (0.05, 5.0)


def timed(call):
    start = time.perf_counter()
    out = call()
    return out, time.perf_counter() - start


def kontrol_pair(objective: str, noise1: Filter, noise2: Filter) -> tuple[float, float]:
    """kontrol's filters for the two noises, judged in our objective, and its time (s)."""
    from kontrol.complementary_filter import synthesis
    n1, n2 = (control.tf(*n.polynomials()) for n in (noise1, noise2))
    method = synthesis.hinfcomplementary if objective == "hinf" else synthesis.h2complementary
    (h1, h2), seconds = timed(lambda: method(n1, n2))
    judge = (lambda n: control.ss(n)) if objective == "hinf" else (lambda n: _band_pass(BAND) * control.ss(n))
    return _norm([control.ss(h1), control.ss(h2)], [judge(n1), judge(n2)], objective), seconds


def kontrol_rms(noise1: Filter, noise2: Filter, band_hz) -> tuple[float, float]:
    """kontrol's H-infinity filters' peak and rms (over ``band_hz``) on the two noises."""
    from kontrol.complementary_filter import synthesis
    n1, n2 = (control.tf(*n.polynomials()) for n in (noise1, noise2))
    filters = [control.ss(h) for h in synthesis.hinfcomplementary(n1, n2)]
    plain = [control.ss(n1), control.ss(n2)]
    return _norm(filters, plain, "hinf"), _rms(filters, plain, band_hz)


def main() -> None:
    warnings.simplefilter("ignore")
    print(f"{'design':44s} {'ours':>11s} {'time':>7s} {'kontrol':>11s} {'time':>7s} {'ours/kontrol':>12s}")
    for objective in ("hinf", "h2"):
        for names, pair in ((("pos", "geo"), (POS, GEO)), (("geo", "t240"), (GEO, T240))):
            band = BAND if objective == "h2" else None
            ours, seconds = timed(lambda: optimal_blend(dict(zip(names, pair)), objective=objective, band_hz=band))
            theirs, their_seconds = kontrol_pair(objective, *pair)
            what = f"{objective} {names[0]} / {names[1]}" + (f" in {BAND[0]:g}-{BAND[1]:g} Hz" if band else "")
            print(f"{what:44s} {ours.achieved:11.4e} {seconds:6.2f}s {theirs:11.4e} {their_seconds:6.2f}s "
                  f"{ours.achieved / theirs:12.4f}")
    print("\nthe default ('mixed'): peak and rms over the noises' band, against kontrol's H-infinity filters")
    for names, pair in ((("pos", "geo"), (POS, GEO)), (("geo", "t240"), (GEO, T240))):
        ours, seconds = timed(lambda: optimal_blend(dict(zip(names, pair))))
        peak, rms = kontrol_rms(*pair, ours.rms_band_hz)
        print(f"{'mixed ' + ' / '.join(names):44s} peak {ours.peak:.4e} rms {ours.rms:.4e} in {seconds:.2f}s; "
              f"kontrol peak {peak:.4e} rms {rms:.4e}; limit {ours.limit:.4e} (rms), order {ours.order}")
    alone = [
        ("hinf pos / geo / t240", lambda: optimal_blend({"pos": POS, "geo": GEO, "t240": T240}, objective="hinf")),
        ("mixed pos / geo / t240", lambda: optimal_blend({"pos": POS, "geo": GEO, "t240": T240})),
        ("hinf three, each best in its band, weighted",
         lambda: optimal_blend({"pos": POS, "geo": GEO_HF, "t240": T240_HF}, weight=FLAT, objective="hinf")),
        ("hinf pos / geo, weighted", lambda: optimal_blend({"pos": POS, "geo": GEO_HF}, weight=FLAT, objective="hinf")),
        ("h2 pos / geo / t240 in 0.01-10 Hz",
         lambda: optimal_blend({"pos": POS, "geo": GEO, "t240": T240}, objective="h2", band_hz=(0.01, 10.0))),
        ("sensor correction with tilt, h2", lambda: sensor_correction(GROUND, SEISMOMETER, tilt=TILT)),
    ]
    print()
    for what, call in alone:
        blend, seconds = timed(call)
        name, best = blend.best_baseline
        print(f"{what:44s} {blend.achieved:11.4e} {seconds:6.2f}s  limit {blend.limit:.4e}, order {blend.order}; "
              f"best baseline {name} {best:.4e} ({best / blend.achieved:.3g} x)")
    for name in ("bsc_reference", "bsc_optimal", "bsc_corrected"):
        _, seconds = timed(lambda: build(load_model(name)))
        print(f"build {name:38s} {seconds:19.2f}s")


if __name__ == "__main__":
    main()

"""The ``idwb`` command line: a thin layer over the Python API."""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from .equilibrium import EquilibriumError
from .errors import ModelError
from .linear import linearize
from .modelfile import builtin_names, load_model
from .signals import build


def _model_report(args) -> int:
    mech = linearize(load_model(args.model))
    eq = mech.equilibrium
    if args.json:
        print(json.dumps({
            "model": mech.model.name,
            "equilibrium": {"iterations": eq.iterations, "max_residual": eq.max_residual,
                            "history": eq.history},
            "modes": mech.modes.records(),
        }, indent=2))
    else:
        print(mech.model.summary())
        print(eq)
        print(mech.modes)
    return 0


def _signals(args) -> int:
    inputs, outputs = build(load_model(args.model)).signals()
    print(f"inputs ({len(inputs)}):")
    for s in inputs:
        print(f"  {s}")
    print(f"outputs ({len(outputs)}):")
    for s in outputs:
        print(f"  {s}")
    return 0


def _frequencies(text: str | None) -> np.ndarray:
    if text is None:
        return np.logspace(-1, 3, 501)
    try:
        freqs = np.array([float(f) for f in text.split(",")])
    except ValueError:
        raise SystemExit(f"idwb: --freqs takes comma-separated frequencies in Hz, not '{text}'") from None
    if np.any(freqs <= 0):
        raise SystemExit("idwb: --freqs must be positive (Hz)")
    return freqs


def _transfer(args) -> int:
    system = build(load_model(args.model))
    freqs = _frequencies(args.freqs)
    closed = not args.open_loop
    try:
        h = system.transfer(args.input, args.output, freqs, closed=closed, open=args.open or ())
    except KeyError as exc:
        print(f"idwb: {exc.args[0]}", file=sys.stderr)
        return 2
    inputs, outputs = system.signals()
    unit_in = next((s.unit for s in inputs if s.name == args.input), "")
    unit_out = next((s.unit for s in outputs if s.name == args.output), "")
    unit = f"{unit_out or '1'}/{unit_in or '1'}"
    loops = "open loop" if not closed else ("closed loop" + (f", opened: {', '.join(args.open)}" if args.open else ""))
    if args.plot:
        from .plots import bode
        bode(freqs, [h], [f"{args.input} -> {args.output}"], unit=unit,
             title=f"{system.model.name}: {loops}", path=args.plot)
    if args.json:
        print(json.dumps({"model": system.model.name, "input": args.input, "output": args.output,
                          "unit": unit, "closed_loop": closed, "opened": args.open or [],
                          "frequency_hz": freqs.tolist(), "real": h.real.tolist(), "imag": h.imag.tolist(),
                          "magnitude": np.abs(h).tolist(), "phase_deg": np.degrees(np.angle(h)).tolist()},
                         indent=1))
    else:
        print(f"{system.model.name}: {args.input} -> {args.output} [{unit}], {loops}")
        print(f"{'frequency (Hz)':>15} {'magnitude':>13} {'phase (deg)':>12}")
        for f, v in zip(freqs, h):
            print(f"{f:>15.6g} {abs(v):>13.6g} {np.degrees(np.angle(v)):>12.2f}")
    return 0


def _demo(args) -> int:
    # The best end-to-end path that exists so far: the quad's modes, then its top-mass
    # damping switched on and off.
    print("idwb demo 1/2: the built-in quad2005 model")
    _model_report(argparse.Namespace(model="quad2005", json=False))
    system = build(load_model("quad2005_damped"))
    print("\nidwb demo 2/2: quad2005_damped, ground to test-mass longitudinal motion (m/m)")
    freqs = np.array([0.44, 1.0, 2.0, 3.4, 10.0])
    on = np.abs(system.transfer("structure_x", "tst_x", freqs))
    off = np.abs(system.transfer("structure_x", "tst_x", freqs, open=list(system.loops)))
    print(f"{'frequency (Hz)':>15} {'damping on':>12} {'damping off':>12}")
    for f, a, b in zip(freqs, on, off):
        print(f"{f:>15.3g} {a:>12.4g} {b:>12.4g}")
    return 0


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="idwb", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)
    model_help = "a model file (.toml) or a built-in model: " + ", ".join(builtin_names())

    m = sub.add_parser("model", help="equilibrium and modes of a model")
    m.add_argument("model", help=model_help)
    m.add_argument("--json", action="store_true", help="print one JSON object")
    m.set_defaults(run=_model_report)

    s = sub.add_parser("signals", help="list the named inputs and outputs of a model")
    s.add_argument("model", help=model_help)
    s.set_defaults(run=_signals)

    t = sub.add_parser("tf", help="a transfer function of a model, by input and output name")
    t.add_argument("model", help=model_help)
    t.add_argument("--input", required=True, help="input signal (see idwb signals MODEL)")
    t.add_argument("--output", required=True, help="output signal")
    t.add_argument("--freqs", help="comma-separated frequencies in Hz (default 0.1-1000 Hz, 501 points)")
    t.add_argument("--open-loop", action="store_true", help="with every control law open")
    t.add_argument("--open", nargs="+", metavar="LAW", help="open these control laws only")
    t.add_argument("--json", action="store_true", help="print JSON with frequency_hz, real, imag")
    t.add_argument("--plot", metavar="FILE", help="draw a Bode plot into FILE (png, pdf, svg)")
    t.set_defaults(run=_transfer)

    d = sub.add_parser("demo", help="the end-to-end demonstration")
    d.set_defaults(run=_demo)
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    try:
        return args.run(args)
    except (ModelError, EquilibriumError) as exc:
        print(f"idwb: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

"""The ``idwb`` command line: a thin layer over the Python API."""

from __future__ import annotations

import argparse
import json
import sys

from .equilibrium import EquilibriumError
from .errors import ModelError
from .linear import linearize
from .modelfile import builtin_names, load_model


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
    inputs, outputs = linearize(load_model(args.model)).signals()
    print(f"inputs ({len(inputs)}):")
    for s in inputs:
        print(f"  {s}")
    print(f"outputs ({len(outputs)}):")
    for s in outputs:
        print(f"  {s}")
    return 0


def _demo(args) -> int:
    # The best end-to-end path that exists so far: build the quad, print its modes.
    print("idwb demo: the built-in quad2005 model")
    return _model_report(argparse.Namespace(model="quad2005", json=False))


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

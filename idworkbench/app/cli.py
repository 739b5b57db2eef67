"""The ``idwb`` command line: a thin layer over the Python API.

This module holds the arguments and the checks made before any work; the commands
themselves are in :mod:`idworkbench.app.model_commands` and
:mod:`idworkbench.app.control_commands`, imported only when one runs (so that
``idwb --help`` and an argument error need no numerical library)."""

from __future__ import annotations

import argparse
import importlib
import math
import sys

from .. import builtin
from ..errors import WorkbenchError, user_errors


def _command(name: str):
    """The command ``module:function`` of this package, imported when it runs."""
    module, function = name.split(":")

    def run(args) -> int:
        return getattr(importlib.import_module(f"idworkbench.app.{module}"), function)(args)
    return run


def _frequencies(text: str) -> list[float]:
    """--freqs: comma-separated finite positive frequencies in Hz."""
    try:
        freqs = [float(f) for f in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"comma-separated frequencies in Hz, not {text!r}") from None
    if not all(math.isfinite(f) and f > 0 for f in freqs):
        raise argparse.ArgumentTypeError(f"frequencies must be finite and positive (Hz), not {text!r}")
    return freqs


def _number(kind: str, low: float, inclusive: bool):
    """An argparse type for a finite number above ``low`` (or at least, ``inclusive``)."""
    def convert(text: str):
        try:
            value = int(text) if kind == "int" else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{'a whole number' if kind == 'int' else 'a number'}, not {text!r}") \
                from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"{text} is not a finite number")
        if not (value >= low if inclusive else value > low):
            raise argparse.ArgumentTypeError(f"{text} must be {'at least' if inclusive else 'above'} {low:g}")
        return value
    return convert


COUNT, POSITIVE, NONNEGATIVE = _number("int", 1, True), _number("float", 0, False), _number("float", 0, True)
SEED = _number("int", 0, True)


def _band(text: str) -> tuple[float, float]:
    """--band LOW:HIGH in Hz, 0 < LOW < HIGH."""
    try:
        lo, hi = (float(x) for x in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"LOW:HIGH in Hz, not {text!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo < hi):
        raise argparse.ArgumentTypeError(f"0 < LOW < HIGH (Hz), not {text!r}")
    return lo, hi


def _controller_order(text: str) -> int:
    """--order of synthesize: 1 to the limit of a fixed-order controller."""
    from ..limits import CONTROLLER_ORDER
    order = COUNT(text)
    if order > CONTROLLER_ORDER:
        raise argparse.ArgumentTypeError(f"{order} states is over the limit of {CONTROLLER_ORDER} for a fixed order")
    return order


def _order(text: str):
    """--order N (a whole number, at least 1) or 'auto'."""
    return text if text == "auto" else COUNT(text)


def _orders(text: str) -> range:
    """--orders LO:HI, 1 <= LO < HI."""
    try:
        lo, hi = (int(x) for x in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"LO:HI whole numbers, not {text!r}") from None
    if not 1 <= lo < hi:
        raise argparse.ArgumentTypeError(f"1 <= LO < HI, not {text!r}")
    return range(lo, hi + 1, max(1, (hi - lo) // 10))


def _foton_prefix(text: str) -> str:
    from synthesis.errors import SynthesisError
    from synthesis.export import check_foton_prefix
    try:
        return check_foton_prefix(text)
    except SynthesisError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


MAP_HELP = ("a channel map file (.toml: data channels to model signals, with calibrations; "
            "see idworkbench.data.channelmap) or DATA=MODEL renames")


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="idwb", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)
    model_help = "a model file (.toml) or a built-in model: " + ", ".join(builtin.names("models"))

    m = sub.add_parser("model", help="equilibrium and modes of a model")
    m.add_argument("model", help=model_help)
    m.add_argument("--json", action="store_true", help="print one JSON object")
    m.set_defaults(run=_command("model_commands:model_command"))

    s = sub.add_parser("signals", help="list the named inputs and outputs of a model")
    s.add_argument("model", help=model_help)
    s.set_defaults(run=_command("model_commands:signals_command"))

    t = sub.add_parser("tf", help="a transfer function of a model, by input and output name")
    t.add_argument("model", help=model_help)
    t.add_argument("--input", required=True, help="input signal (see idwb signals MODEL)")
    t.add_argument("--output", required=True, help="output signal")
    t.add_argument("--freqs", type=_frequencies, help="comma-separated frequencies in Hz (default 0.1-1000 Hz, 501 points)")
    t.add_argument("--open-loop", action="store_true", help="with every control law open")
    t.add_argument("--open", nargs="+", metavar="LAW", help="open these control laws only")
    t.add_argument("--json", action="store_true", help="print JSON with frequency_hz, real, imag")
    t.add_argument("--plot", metavar="FILE", help="draw a Bode plot into FILE (png, pdf, svg)")
    t.set_defaults(run=_command("model_commands:tf_command"))

    ms = sub.add_parser("measure", help="simulate a measurement of a model (hidden effects with --set)")
    ms.add_argument("model", help=model_help)
    ms.add_argument("--out", required=True, help="HDF5 file to write (never overwritten)")
    ms.add_argument("--set", nargs="+", metavar="ADDRESS=VALUE", help="change the model first (the hidden effect)")
    ms.add_argument("--seed", type=SEED, default=0)
    ms.add_argument("--noise", type=NONNEGATIVE, default=0.01,
                    help="white readout noise at each output, as a fraction of its RMS (default 0.01)")
    ms.add_argument("--inputs", nargs="+", help="drives to excite (default: every actuator)")
    ms.add_argument("--outputs", nargs="+", help="signals to record (default: every sensor)")
    ms.add_argument("--band", type=_band, default=(1.0, 100.0), help="LOW:HIGH in Hz (default 1:100)")
    ms.add_argument("--resolution", type=POSITIVE, help="frequency resolution in Hz (default: LOW)")
    ms.add_argument("--averages", type=COUNT, default=20)
    ms.add_argument("--closed", action="store_true", help="measure with the control laws closed")
    ms.set_defaults(run=_command("model_commands:measure_command"))

    for name, helptext in (("compare", "compare a model with measured transfer functions"),
                           ("diagnose", "which physical effect is the model missing?"),
                           ("fit", "add effects, refit, write a new model file")):
        c = sub.add_parser(name, help=helptext)
        c.add_argument("model", help=model_help)
        c.add_argument("data", help="measurement file (.h5 from idwb measure, .txt, .csv, .mat, DTT .xml)")
        c.add_argument("--map", nargs="+", metavar="FILE | DATA=MODEL", help=MAP_HELP)
        c.add_argument("--closed", action="store_true", help="the data was taken with the loops closed")
        c.add_argument("--outputs", nargs="+", metavar="SIGNAL", help="only these outputs of the data (model names)")
        c.add_argument("--inputs", nargs="+", metavar="SIGNAL", help="only these inputs of the data (model names)")
        c.add_argument("--json", action="store_true")
        c.set_defaults(run=_command(f"model_commands:{name}_command"))
        if name == "compare":
            c.add_argument("--plots", metavar="DIR", help="write Bode overlays, the error map and error vs frequency")
        else:
            c.add_argument("--serial", action="store_true", help="evaluate candidates in this process only")
        if name == "diagnose":
            c.add_argument("--refit", type=COUNT, default=12,
                           help="at most this many candidates refitted (those within reach of the best)")
            c.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="a Dask scheduler to evaluate candidates on")
        if name == "fit":
            how = c.add_mutually_exclusive_group()
            how.add_argument("--effect", nargs="+", metavar="NAME", help="effects to add (default: the best of diagnose)")
            how.add_argument("--kinds", nargs="+", metavar="KIND",
                             help="add every effect of these kinds at once (e.g. mass stiffness length breakoff: "
                                  "a model far from the data in many parameters)")
            how.add_argument("--until-noise", action="store_true",
                             help="repeat diagnose and fit until the noise, with block updates from the modes "
                                  "where single effects stall; the last model is written")
            c.add_argument("--steps", type=COUNT, default=8, help="with --until-noise: at most this many steps")
            c.add_argument("--time-limit", type=POSITIVE, default=600.0, metavar="SECONDS",
                           help="with --until-noise: stop after this long, keeping the best model so far "
                                "(default 600)")
            c.add_argument("--out", required=True, help="new model file (never overwrites)")
            c.add_argument("--plot", metavar="FILE", help="plot the error history falling")

    ident = sub.add_parser("identify", help="identify a state-space model from transfer functions or time series")
    ident.add_argument("data", help="measurement file, or with --fs a time-series matrix (.mat or text)")
    ident.add_argument("--map", nargs="+", metavar="FILE | DATA=MODEL", help=MAP_HELP)
    group = ident.add_mutually_exclusive_group()
    group.add_argument("--order", type=_order, default="auto",
                       help="model order, or 'auto' (the default): chosen from the stabilization diagram and the fit")
    group.add_argument("--orders", type=_orders, metavar="LO:HI", help="a stabilization diagram over these orders")
    ident.add_argument("--inputs", nargs="+", help="input channels (names; with --fs, 1-based columns)")
    ident.add_argument("--outputs", nargs="+", help="output channels (names; with --fs, 1-based columns)")
    ident.add_argument("--fs", type=POSITIVE, help="sample rate of time series, Hz (identified as sampled data)")
    ident.add_argument("--band", type=_band, help="LOW:HIGH in Hz")
    ident.add_argument("--json", action="store_true")
    ident.add_argument("--plots", metavar="DIR", help="write the stabilization diagram (with --orders)")
    ident.add_argument("--out", metavar="FILE.npz", help="write the model (A, B, C, D, names, modes; never overwrites)")
    ident.add_argument("--refine", action="store_true",
                       help="refine by nonlinear least squares; modes get uncertainties")
    ident.set_defaults(run=_command("model_commands:identify_command"))

    sy = sub.add_parser("synthesize", help="design an H-infinity / H2 controller by LMIs")
    sy.add_argument("plant", help="a generalized plant (.npz, .json) or a model (with --spec, or a "
                                  "built-in model that has a built-in specification)")
    sy.add_argument("--objective", choices=["hinf", "h2", "mixed"], help="default: the specification's, or hinf")
    sy.add_argument("--gamma-max", type=float, help="H-infinity bound for --objective mixed")
    sy.add_argument("--spec", help="synthesis specification (.toml): channels and weights")
    sy.add_argument("--json", action="store_true")
    sy.add_argument("--export", choices=["foton", "json", "mat", "npz"], help="export the controller")
    sy.add_argument("--out", help="file to export to (never overwritten)")
    sy.add_argument("--fs", type=POSITIVE, default=16384.0, help="sample rate of the export, Hz (default 16384)")
    sy.add_argument("--prefix", default="CTRL", type=_foton_prefix, help="Foton module name prefix")
    sy.add_argument("--time-limit", type=POSITIVE, default=600.0,
                    help="stop the design after this many seconds (default 600), with the best verified "
                         "controller if a search has one, else the reason")
    sy.add_argument("--stable-controller", action="store_true",
                    help="a controller without unstable poles of its own (H-infinity; the cost in gamma is "
                         "in the notes)")
    sy.add_argument("--order", type=_controller_order,
                    help="a controller of this many states, tuned from the model's own laws (H-infinity; "
                         "the cost against the full-order optimum is in the notes)")
    sy.add_argument("--quiet", action="store_true", help="do not print each solve's progress to stderr")
    sy.set_defaults(run=_command("control_commands:synthesize_command"))

    bu = sub.add_parser("budget", help="noise budget: each source's ASD at a target output")
    bu.add_argument("model", help=model_help)
    bu.add_argument("--spec", help="budget specification (.toml; default: the model's built-in one)")
    bu.add_argument("--plot", metavar="FILE", help="the budget plot (png, pdf, svg)")
    bu.add_argument("--save", metavar="FILE", help="the numbers (.h5 or .txt; never overwritten)")
    bu.add_argument("--json", action="store_true")
    bu.set_defaults(run=_command("control_commands:budget_command"))

    ob = sub.add_parser("observability", help="controllability and observability of every mode")
    ob.add_argument("model", help=model_help)
    ob.add_argument("--json", action="store_true")
    ob.set_defaults(run=_command("control_commands:observability_command"))

    bl = sub.add_parser("blend", help="optimal complementary filters for sensors of one degree of freedom, "
                                      "from their noise")
    bl.add_argument("spec", help="blend specification (.toml): objective = 'mixed' (the default: the least rms "
                                 "with the peak within peak_factor = 1.05 of the least), 'hinf' or 'h2' (with "
                                 "band = [lo, hi] Hz), an optional weight on the blended noise, and "
                                 "[sensors.NAME] tables with "
                                 "noise = { gain, zeros_hz, poles_hz, ... } "
                                 "(an ASD model in the model files' filter convention), an optional weight, and "
                                 "for a horizontal inertial sensor an optional tilt (rad/sqrt(Hz), read as "
                                 "g theta / w^2); a sensor correction is the blend of sensors.ground (the ground "
                                 "motion) and sensors.seismometer")
    bl.add_argument("--plot", metavar="FILE", help="the filters and the blended noise (png, pdf, svg)")
    bl.add_argument("--export", choices=["foton", "json", "mat", "npz"], help="export the filters")
    bl.add_argument("--out", metavar="FILE", help="file to export to (never overwritten)")
    bl.add_argument("--fs", type=POSITIVE, default=16384.0, help="sample rate of the export, Hz (default 16384)")
    bl.add_argument("--prefix", default="BLEND", type=_foton_prefix, help="Foton module name prefix")
    bl.add_argument("--json", action="store_true")
    bl.set_defaults(run=_command("control_commands:blend_command"))

    rv = sub.add_parser("review", help="design review of a reference design: isolation, budget and "
                                       "requirement, global loop, controllability and observability")
    rv.add_argument("model", help=model_help)
    rv.add_argument("--spec", help="review specification (.toml; default: the model's built-in one)")
    rv.add_argument("--plot", metavar="FILE", help="the budget plot (png, pdf, svg)")
    rv.add_argument("--blends-plot", metavar="FILE",
                    help="each blend target's ASD, hand-set and designed (png, pdf, svg)")
    rv.add_argument("--json", action="store_true")
    rv.set_defaults(run=_command("control_commands:review_command"))

    rp = sub.add_parser("report", help="a self-contained HTML report (figures embedded, offline)")
    rp.add_argument("kind", choices=["model", "compare", "identify", "control", "budget", "observability",
                                     "review", "all"])
    rp.add_argument("model", help=model_help + " (for identify: any model, only the data is used)")
    rp.add_argument("--data", help="measurement file (kinds compare and identify)")
    rp.add_argument("--map", nargs="+", metavar="FILE | DATA=MODEL", help=MAP_HELP)
    rp.add_argument("--out", required=True, help="HTML file to write (never overwritten)")
    rp.add_argument("--spec", help="budget, synthesis or review specification (default: the model's built-in one)")
    rp.add_argument("--input", help="with kind model: a transfer function to plot, from this input")
    rp.add_argument("--output", help="... to this output")
    rp.set_defaults(run=_command("control_commands:report_command"))

    d = sub.add_parser("demo", help="the end-to-end demonstration")
    d.add_argument("--out", default="demo-output", help="folder for the demo's plots (default demo-output)")
    d.set_defaults(run=_command("control_commands:demo_command"))
    for command in sub.choices.values():
        command.add_argument("--debug", action="store_true", help="show the traceback of an error")
        if any(a.dest in FIGURES + ("plots",) for a in command._actions):
            command.add_argument("--force", action="store_true", help="overwrite existing figures")
    return p


# Files each command writes, by argument: never overwritten (figures: unless --force)
WRITES = {"measure": ("out",), "fit": ("out",), "report": ("out",), "synthesize": ("out",), "budget": ("save",),
          "identify": ("out",), "blend": ("out",)}
FIGURES = ("plot", "blends_plot")       # figure flags, of any command



def _preflight(args) -> None:
    """Every output checked before any work: its folder exists and is writable, and
    nothing there is overwritten (figures only with --force)."""
    import os
    from pathlib import Path
    flag = lambda dest: "--" + dest.replace("_", "-")
    outputs = [(flag(k), getattr(args, k, None)) for k in WRITES.get(args.command, ()) + FIGURES]
    outputs = [(name, value) for name, value in outputs if value]
    figures = {flag(k) for k in FIGURES}
    files = [value for name, value in outputs if name not in figures]
    # two outputs of one command never share a path: the second would replace the first
    # (`fit --out x.png --plot x.png` wrote the model, then the figure over it)
    for k, (name, value) in enumerate(outputs):
        for other, there in outputs[:k]:
            if os.path.abspath(value) == os.path.abspath(there):
                raise WorkbenchError(f"{other} and {name} name the same file: one would overwrite the other",
                                     file=str(value), expected="a different path for each output")
    for name, value in outputs:
        if name in figures:
            _check_figure_format(Path(value))
    for path in (Path(value) for _, value in outputs):
        folder = path.parent if str(path.parent) else Path(".")
        if not folder.is_dir() or not os.access(folder, os.W_OK):
            raise WorkbenchError("cannot write here: the folder does not exist or is not writable", file=str(path),
                                 expected="an existing, writable folder")
        if path.exists() and (str(path) in files or not args.force):
            raise FileExistsError(f"{path} exists; choose another name "
                                  + ("(files are never overwritten)" if str(path) in files
                                     else "(or --force to overwrite a figure)"))
    plots = getattr(args, "plots", None)
    if plots:
        folder = Path(plots)
        parent = folder.parent if str(folder.parent) else Path(".")
        if not parent.is_dir():
            raise WorkbenchError("the folder for the figures cannot be made: its parent does not exist", file=str(folder))
        if folder.is_dir() and any(folder.iterdir()) and not args.force:
            raise FileExistsError(f"{folder} holds files already; choose another folder (or --force to overwrite figures)")
        try:
            folder.mkdir(exist_ok=True)
        except OSError as err:
            raise WorkbenchError(f"the folder for the figures cannot be made ({err.strerror})", file=str(folder),
                                 expected="a folder in a writable place") from None
        if not os.access(folder, os.W_OK):
            raise WorkbenchError("the folder for the figures is not writable", file=str(folder),
                                 expected="a writable folder")


def _check_figure_format(path) -> None:
    """A figure's file type is one matplotlib writes (checked before any work: `tf --plot
    x.xyz` had computed, then ended in matplotlib's ValueError)."""
    from matplotlib.backend_bases import FigureCanvasBase
    formats = FigureCanvasBase.get_supported_filetypes()
    if path.suffix.lstrip(".").lower() not in formats:
        raise WorkbenchError(f"figures cannot be written as {path.suffix or 'a file without a type'}", file=str(path),
                             expected="a name ending in " + ", ".join(f".{k}" for k in sorted(formats)))


def main(argv: list[str] | None = None) -> int:
    p = parser()
    args = p.parse_args(argv)
    if args.command in ("synthesize", "blend") and args.export and not args.out:
        p.error(f"{args.command} --export needs --out FILE")
    try:
        _preflight(args)
        return args.run(args)
    except user_errors() as exc:
        if args.debug:
            raise
        print(f"idwb: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:          # the reader (head, less) has gone: not an error
        sys.stderr.close()
        return 0


if __name__ == "__main__":
    sys.exit(main())

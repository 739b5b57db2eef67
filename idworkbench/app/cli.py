"""The ``idwb`` command line: a thin layer over the Python API."""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import sys

import numpy as np

from ..errors import ModelError, WorkbenchError, user_errors
from ..model.modelfile import builtin_names, load_model
from ..physics.mechanics import linearize
from ..system.signals import build


def _print_json(record) -> None:
    """Strict JSON (no NaN or Infinity, which strict parsers reject): null instead."""
    def plain(x):
        if isinstance(x, dict):
            return {k: plain(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [plain(v) for v in x]
        if isinstance(x, (float, np.floating)):
            return float(x) if np.isfinite(x) else None
        if isinstance(x, np.integer):
            return int(x)
        if isinstance(x, np.bool_):
            return bool(x)
        return x
    print(json.dumps(plain(record), indent=1, allow_nan=False))


def _model_report(args) -> int:
    mech = linearize(load_model(args.model))
    eq = mech.equilibrium
    if args.json:
        _print_json({"model": mech.model.name, "equilibrium": eq.to_dict(), **mech.modes().to_dict()})
    else:
        print(mech.model.summary())
        print(eq)
        print(mech.modes())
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


def _frequencies(text: str) -> np.ndarray:
    """--freqs: comma-separated finite positive frequencies in Hz."""
    try:
        freqs = np.array([float(f) for f in text.split(",")])
    except ValueError:
        raise argparse.ArgumentTypeError(f"comma-separated frequencies in Hz, not {text!r}") from None
    if not (np.all(np.isfinite(freqs)) and np.all(freqs > 0)):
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
        if not (np.isfinite(value) and (value >= low if inclusive else value > low)):
            raise argparse.ArgumentTypeError(f"{text} must be {'at least' if inclusive else 'above'} {low:g}")
        return value
    return convert


COUNT, POSITIVE, NONNEGATIVE = _number("int", 1, True), _number("float", 0, False), _number("float", 0, True)
SEED = _number("int", 0, True)


def _transfer(args) -> int:
    system = build(load_model(args.model))
    freqs = np.logspace(-1, 3, 501) if args.freqs is None else args.freqs
    closed = not args.open_loop
    h = system.response(args.input, args.output, freqs, closed=closed, open=args.open or ())
    inputs, outputs = system.signals()
    unit_in = next((s.unit for s in inputs if s.name == args.input), "")
    unit_out = next((s.unit for s in outputs if s.name == args.output), "")
    unit = f"{unit_out or '1'}/{unit_in or '1'}"
    loops = "open loop" if not closed else ("closed loop" + (f", opened: {', '.join(args.open)}" if args.open else ""))
    # a response of an unstable system is not what the hardware shows: said wherever one is shown
    modes = system.modes(closed=closed, open=args.open or ())
    unstable = [f"{f:.4g} Hz" for f, ok in zip(modes.frequency_hz, modes.stable) if not ok]
    stability = (f"UNSTABLE: {len(unstable)} unstable mode(s) ({', '.join(unstable[:4])}); this response is not "
                 "what the hardware shows" if unstable else "stable")
    if args.plot:
        from ..plots import bode
        bode(freqs, [h], [f"{args.input} -> {args.output}"], unit=unit,
             title=f"{system.model.name}: {loops}", path=args.plot)
    if args.json:
        _print_json({"model": system.model.name, "input": args.input, "output": args.output,
                     "unit": unit, "closed_loop": closed, "opened": args.open or [],
                     "stable": not unstable, "unstable_modes_hz": [float(f) for f, ok in
                                                                   zip(modes.frequency_hz, modes.stable) if not ok],
                     "frequency_hz": freqs.tolist(), "real": h.real.tolist(), "imag": h.imag.tolist(),
                     "magnitude": np.abs(h).tolist(), "phase_deg": np.degrees(np.angle(h)).tolist()})
    else:
        print(f"{system.model.name}: {args.input} -> {args.output} [{unit}], {loops}, {stability}")
        print(f"{'frequency (Hz)':>15} {'magnitude':>13} {'phase (deg)':>12}")
        for f, v in zip(freqs, h):
            print(f"{f:>15.6g} {abs(v):>13.6g} {np.degrees(np.angle(v)):>12.2f}")
    return 0


def _assignments(items: list[str] | None) -> dict[str, float | str]:
    out = {}
    for item in items or []:
        address, sep, value = item.partition("=")
        if not sep:
            raise WorkbenchError(f"--set takes ADDRESS=VALUE, not {item!r}", key="--set")
        try:
            out[address.strip()] = float(value)
        except ValueError:
            out[address.strip()] = value.strip()       # an expression in the parameters
    return out


def _band(text: str) -> tuple[float, float]:
    """--band LOW:HIGH in Hz, 0 < LOW < HIGH."""
    try:
        lo, hi = (float(x) for x in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"LOW:HIGH in Hz, not {text!r}") from None
    if not (np.isfinite(lo) and np.isfinite(hi) and 0 < lo < hi):
        raise argparse.ArgumentTypeError(f"0 < LOW < HIGH (Hz), not {text!r}")
    return lo, hi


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


def _measure(args) -> int:
    from ..data.simulate import measure_model
    data = measure_model(load_model(args.model), _assignments(args.set), inputs=args.inputs, outputs=args.outputs,
                         band_hz=args.band, resolution_hz=args.resolution, averages=args.averages,
                         readout_noise=args.noise, closed=args.closed, seed=args.seed)
    path = data.save(args.out)
    print(f"{data}\nwritten to {path}")
    return 0


def _load_data(args, model=None):
    """The measurement, through the channel map when there is one (--map): data
    channels it neither maps nor finds among the ``model``'s signals are left out, with
    a note; then the channels chosen by --outputs / --inputs (model signal names)."""
    from ..data.channelmap import channel_map, notes
    from ..data.measurement import TransferData
    data = TransferData.load(args.data)
    mapping = channel_map(args.map)
    if mapping:
        system = None if model is None else build(model)
        data = mapping.apply(data, None if system is None else system.input_names() + system.output_names())
        for note in notes(data):
            print(f"idwb: note: {note}", file=sys.stderr)
    return data.select(outputs=getattr(args, "outputs", None), inputs=getattr(args, "inputs", None))


def _compare(args) -> int:
    from ..fitting.compare import compare
    model = load_model(args.model)
    result = compare(build(model), _load_data(args, model), closed=args.closed)
    plots = result.plots(args.plots) if args.plots else []
    if args.json:
        _print_json({**result.to_dict(), "plots": [str(p) for p in plots]})
    else:
        print(result)
        for p in plots:
            print(f"plot: {p}")
    return 0


def _progress(label: str):
    from tqdm import tqdm
    bar = None

    def update(done, total):
        nonlocal bar
        if bar is None:
            bar = tqdm(total=total, desc=label, file=sys.stderr, leave=False)
        bar.update(done - bar.n)
        if done == total:
            bar.close()
    return update


def _diagnose(args) -> int:
    from ..fitting.diagnose import diagnose
    executor = None if args.serial else (args.scheduler or "local")
    model = load_model(args.model)
    result = diagnose(model, _load_data(args, model), refit=args.refit, closed=args.closed,
                      executor=executor, progress=_progress("ranking candidates"))
    if args.json:
        _print_json(result.to_dict())
    else:
        print(result)
    return 0


def _fit(args) -> int:
    from pathlib import Path
    from ..fitting.diagnose import fit
    from ..model.modelfile import save_model
    out = Path(args.out)          # checked before any work: new, in a writable folder
    if args.until_noise:
        return _loop(args, out)
    model = load_model(args.model)
    fitted, candidates = fit(model, _load_data(args, model), args.effect, closed=args.closed,
                             kinds=args.kinds, executor=None if args.serial else "local",
                             progress=_progress("ranking candidates"))
    save_model(fitted, out)
    step = fitted.history[-1]
    if args.json:
        _print_json({"out": str(out), "step": step, "effects": [c.to_dict() for c in candidates]})
    else:
        for c in candidates:
            print(c.describe())
        print(f"chi2 per point {step['chi2_before']:.4g} -> {step['chi2_after']:.4g}; written to {out}")
    if args.plot:
        from ..plots import error_history
        error_history(fitted.history, args.plot)
    return 0


def _loop(args, out) -> int:
    """``idwb fit --until-noise``: the loop to the noise or its stated stop."""
    from ..fitting.loop import run_loop
    from ..model.modelfile import save_model
    model = load_model(args.model)
    written = []

    def write(step_model):
        # each step's model as the step ends: a run stopped part-way keeps what it reached
        save_model(step_model, out, replace_own=bool(written))
        written.append(True)

    result = run_loop(model, _load_data(args, model), closed=args.closed, max_steps=args.steps,
                      executor=None if args.serial else "local", progress=_progress("ranking candidates"),
                      on_step=None if args.json else print, on_model=write)
    save_model(result.model, out, replace_own=bool(written))
    if args.json:
        _print_json({"out": str(out), **result.to_dict()})
    else:
        print(f"chi2 per point {result.chi2_before:.4g} -> {result.chi2_after:.4g}: {result.stopped}; "
              f"written to {out}")
    if args.plot:
        from ..plots import error_history
        error_history(result.model.history, args.plot)
    return 0


def _identify(args) -> int:
    from sysid.modal import identify_modes
    from ..data.measurement import read_time_series
    if args.fs:
        data = read_time_series(args.data, args.fs, args.inputs, args.outputs)
    else:
        data = _load_data(args)
    if args.band:
        data = data.select(band_hz=args.band)
    result = identify_modes(data.frequency_hz, data.response, data.uncertainty,
                            order=None if args.order == "auto" else args.order, orders=args.orders,
                            refine=args.refine, sample_rate=args.fs, inputs=data.inputs, outputs=data.outputs)
    if args.plots and result.stabilization is not None:
        from pathlib import Path
        result.plot(Path(args.plots) / "stabilization.png")
    if args.out:
        result.save(args.out)
    if args.json:
        _print_json({**result.to_dict(), "inputs": data.inputs, "outputs": data.outputs})
    else:
        print(result)
        if args.out:
            print(f"model written to {args.out}")
    unfitted = result.verdict.unfitted_inputs
    if unfitted:
        print(f"idwb identify: the model does not carry the responses to {', '.join(unfitted)}", file=sys.stderr)
        return 1
    return 0


def _design(args):
    """The design that ``idwb synthesize`` asked for: a plant file as it is, or a model
    through its specification."""
    from pathlib import Path
    from synthesis.plant import load_plant
    from ..controls.design import design_controller
    from ..controls.spec import builtin_spec, read_spec
    if Path(args.plant).suffix in (".npz", ".json"):
        return design_controller(load_plant(args.plant), objective=args.objective, gamma_max=args.gamma_max,
                                 time_limit=args.time_limit, stable_controller=args.stable_controller,
                                 order=args.order)
    model = load_model(args.plant)
    spec_path = args.spec or builtin_spec(model.name)
    if spec_path is None:
        raise ModelError("a model needs a synthesis specification", file=args.plant,
                         expected="--spec FILE (see idworkbench.controls.spec for the format)")
    return design_controller(model, read_spec(spec_path), objective=args.objective, gamma_max=args.gamma_max,
                             time_limit=args.time_limit, stable_controller=args.stable_controller,
                             order=args.order)


@contextlib.contextmanager
def _library_log(logger: str, quiet: bool):
    """The library's INFO log (each solve, with its time) on stderr while the command runs."""
    log, level = logging.getLogger(logger), logging.getLogger(logger).level
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("idwb: %(message)s"))
    if not quiet:
        log.addHandler(handler)
        log.setLevel(logging.INFO)
    try:
        yield
    finally:
        log.removeHandler(handler)
        log.setLevel(level)


def _synthesize(args) -> int:
    from synthesis.export import export_controller
    with _library_log("synthesis", quiet=args.quiet):
        result = _design(args)
    summary = result.to_dict()
    if args.export:
        summary["export"] = export_controller(result.design.controller, args.export, args.out, sample_rate=args.fs,
                                              prefix=args.prefix, summary=summary)
    _print_result(args, summary, result)
    return 0 if result.succeeded else 1


def _print_result(args, summary: dict, result) -> None:
    """The result as JSON or as text, and what was exported (its warning on stderr)."""
    if args.json:
        _print_json(summary)
    else:
        print(result)
        if args.export:
            print(f"exported: {summary['export']}")
    if args.export and "warning" in summary["export"]:
        print(f"idwb: warning: {summary['export']['warning']}", file=sys.stderr)


def _budget(args) -> int:
    from ..analysis.budget import builtin_budget, compute_budget, read_budget_spec
    model = load_model(args.model)
    system = build(model)
    spec_path = args.spec or builtin_budget(model.name)
    if spec_path is None:
        raise ModelError("a noise budget needs a specification", file=args.model,
                         expected="--spec FILE (see idworkbench.analysis.budget for the format)")
    budget = compute_budget(system, read_budget_spec(spec_path, system))
    if args.save:
        budget.save(args.save)
    if args.plot:
        budget.plot(args.plot, title=f"{model.name}: noise budget at {budget.target}")
    if args.json:
        _print_json(budget.to_dict())
    else:
        print(budget)
    return 0


def _observability(args) -> int:
    from ..analysis.observability import reachability
    result = reachability(build(load_model(args.model)))
    _print_json(result.to_dict()) if args.json else print(result)
    return 0


def _blend(args) -> int:
    from ..controls.blends import read_blend_spec
    spec = read_blend_spec(args.spec)
    blend = spec.design()
    summary = blend.to_dict()
    if spec.fits:
        summary["noise_fits"] = {name: fit.to_dict() for name, fit in spec.fits.items()}
        if not args.json:
            for name, fit in spec.fits.items():
                print(f"{name}: {fit}")
    if args.export:
        summary["export"] = blend.export(args.export, args.out, sample_rate=args.fs, prefix=args.prefix)
    _print_result(args, summary, blend)
    if args.plot:
        blend.plot(args.plot)
    return 0


def _review(args) -> int:
    from ..analysis.review import builtin_review, read_review_spec, review_design
    model = load_model(args.model)
    spec_path = args.spec or builtin_review(model.name)
    if spec_path is None:
        raise ModelError("a design review needs a specification", file=args.model,
                         expected="--spec FILE (see idworkbench.analysis.review for the format)")
    review = review_design(build(model), read_review_spec(spec_path))
    if args.plot:
        review.budget.plot(args.plot, title=f"{model.name}: noise budget at {review.target}")
    if args.blends_plot:
        if review.blends is None:
            raise ModelError("the review names no designed blends", file=str(spec_path), key="designed_blends",
                             expected='designed_blends = ["MODEL", ...] to plot them')
        review.blends.plot(args.blends_plot)
    _print_json(review.to_dict()) if args.json else print(review)
    return 0


def _report(args) -> int:
    from pathlib import Path
    from ..data.channelmap import channel_map
    from .report import standard_report
    out = Path(args.out)
    report = standard_report(args.kind, args.model, data=args.data, channel_map=channel_map(args.map), spec=args.spec,
                             input=args.input, output=args.output)
    print(f"report: {report.write(out).resolve()}")
    return 0


def _demo(args) -> int:
    from pathlib import Path
    from .demo import run
    run(Path(args.out), progress=_progress)
    return 0


MAP_HELP = ("a channel map file (.toml: data channels to model signals, with calibrations; "
            "see idworkbench.data.channelmap) or DATA=MODEL renames")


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
    t.add_argument("--freqs", type=_frequencies, help="comma-separated frequencies in Hz (default 0.1-1000 Hz, 501 points)")
    t.add_argument("--open-loop", action="store_true", help="with every control law open")
    t.add_argument("--open", nargs="+", metavar="LAW", help="open these control laws only")
    t.add_argument("--json", action="store_true", help="print JSON with frequency_hz, real, imag")
    t.add_argument("--plot", metavar="FILE", help="draw a Bode plot into FILE (png, pdf, svg)")
    t.set_defaults(run=_transfer)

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
    ms.set_defaults(run=_measure)

    for name, helptext, runner in (("compare", "compare a model with measured transfer functions", _compare),
                                   ("diagnose", "which physical effect is the model missing?", _diagnose),
                                   ("fit", "add effects, refit, write a new model file", _fit)):
        c = sub.add_parser(name, help=helptext)
        c.add_argument("model", help=model_help)
        c.add_argument("data", help="measurement file (.h5 from idwb measure, .txt, .csv, .mat, DTT .xml)")
        c.add_argument("--map", nargs="+", metavar="FILE | DATA=MODEL", help=MAP_HELP)
        c.add_argument("--closed", action="store_true", help="the data was taken with the loops closed")
        c.add_argument("--outputs", nargs="+", metavar="SIGNAL", help="only these outputs of the data (model names)")
        c.add_argument("--inputs", nargs="+", metavar="SIGNAL", help="only these inputs of the data (model names)")
        c.add_argument("--json", action="store_true")
        c.set_defaults(run=runner)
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
    ident.set_defaults(run=_identify)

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
    sy.add_argument("--time-limit", type=float, default=600.0,
                    help="stop the design after this many seconds (default 600), with the best verified "
                         "controller if a search has one, else the reason")
    sy.add_argument("--stable-controller", action="store_true",
                    help="a controller without unstable poles of its own (H-infinity; the cost in gamma is "
                         "in the notes)")
    sy.add_argument("--order", type=COUNT,
                    help="a controller of this many states, tuned from the model's own laws (H-infinity; "
                         "the cost against the full-order optimum is in the notes)")
    sy.add_argument("--quiet", action="store_true", help="do not print each solve's progress to stderr")
    sy.set_defaults(run=_synthesize)

    bu = sub.add_parser("budget", help="noise budget: each source's ASD at a target output")
    bu.add_argument("model", help=model_help)
    bu.add_argument("--spec", help="budget specification (.toml; default: the model's built-in one)")
    bu.add_argument("--plot", metavar="FILE", help="the budget plot (png, pdf, svg)")
    bu.add_argument("--save", metavar="FILE", help="the numbers (.h5 or .txt; never overwritten)")
    bu.add_argument("--json", action="store_true")
    bu.set_defaults(run=_budget)

    ob = sub.add_parser("observability", help="controllability and observability of every mode")
    ob.add_argument("model", help=model_help)
    ob.add_argument("--json", action="store_true")
    ob.set_defaults(run=_observability)

    bl = sub.add_parser("blend", help="optimal complementary filters for sensors of one degree of freedom, "
                                      "from their noise")
    bl.add_argument("spec", help="blend specification (.toml): objective = 'hinf' or 'h2' (with band = [lo, hi] "
                                 "Hz), an optional weight on the blended noise, and [sensors.NAME] tables with "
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
    bl.set_defaults(run=_blend)

    rv = sub.add_parser("review", help="design review of a reference design: isolation, budget and "
                                       "requirement, global loop, controllability and observability")
    rv.add_argument("model", help=model_help)
    rv.add_argument("--spec", help="review specification (.toml; default: the model's built-in one)")
    rv.add_argument("--plot", metavar="FILE", help="the budget plot (png, pdf, svg)")
    rv.add_argument("--blends-plot", metavar="FILE",
                    help="each blend target's ASD, hand-set and designed (png, pdf, svg)")
    rv.add_argument("--json", action="store_true")
    rv.set_defaults(run=_review)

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
    rp.set_defaults(run=_report)

    d = sub.add_parser("demo", help="the end-to-end demonstration")
    d.add_argument("--out", default="demo-output", help="folder for the demo's plots (default demo-output)")
    d.set_defaults(run=_demo)
    for command in sub.choices.values():
        command.add_argument("--debug", action="store_true", help="show the traceback of an error")
        if any(a.dest in ("plot", "plots") for a in command._actions):
            command.add_argument("--force", action="store_true", help="overwrite existing figures")
    return p


# Files each command writes, by argument: never overwritten (figures: unless --force)
WRITES = {"measure": ("out",), "fit": ("out",), "report": ("out",), "synthesize": ("out",), "budget": ("save",),
          "identify": ("out",)}


def _preflight(args) -> None:
    """Every output checked before any work: its folder exists and is writable, and
    nothing there is overwritten (figures only with --force)."""
    import os
    from pathlib import Path
    outputs = [(f"--{k}", getattr(args, k, None)) for k in WRITES.get(args.command, ()) + ("plot",)]
    outputs = [(flag, value) for flag, value in outputs if value]
    files = [value for flag, value in outputs if flag != "--plot"]
    # two outputs of one command never share a path: the second would replace the first
    # (`fit --out x.png --plot x.png` wrote the model, then the figure over it)
    for k, (flag, value) in enumerate(outputs):
        for other, there in outputs[:k]:
            if os.path.abspath(value) == os.path.abspath(there):
                raise WorkbenchError(f"{other} and {flag} name the same file: one would overwrite the other",
                                     file=str(value), expected="a different path for each output")
    for flag, value in outputs:
        if flag == "--plot":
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

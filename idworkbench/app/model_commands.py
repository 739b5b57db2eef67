"""The commands on models and measurements: model, signals, tf, measure, compare,
diagnose, fit (and the loop), identify. Each takes the parsed arguments and returns
the exit code; the command line (:mod:`idworkbench.app.cli`) imports this module only
when one of them runs."""

from __future__ import annotations

import sys

import numpy as np

from ..errors import WorkbenchError
from ..model.modelfile import load_model
from ..physics.mechanics import linearize
from ..system.signals import build
from .output import print_json, progress


def model_command(args) -> int:
    mech = linearize(load_model(args.model))
    eq = mech.equilibrium
    if args.json:
        print_json({"model": mech.model.name, "equilibrium": eq.to_dict(), **mech.modes().to_dict()})
    else:
        print(mech.model.summary())
        print(eq)
        print(mech.modes())
    return 0


def signals_command(args) -> int:
    inputs, outputs = build(load_model(args.model)).signals()
    print(f"inputs ({len(inputs)}):")
    for s in inputs:
        print(f"  {s}")
    print(f"outputs ({len(outputs)}):")
    for s in outputs:
        print(f"  {s}")
    return 0


def tf_command(args) -> int:
    system = build(load_model(args.model))
    freqs = np.logspace(-1, 3, 501) if args.freqs is None else np.asarray(args.freqs)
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
        print_json({"model": system.model.name, "input": args.input, "output": args.output,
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


def measure_command(args) -> int:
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
    from ..data.files import load_measurement
    data = load_measurement(args.data)
    mapping = channel_map(args.map)
    if mapping:
        system = None if model is None else build(model)
        data = mapping.apply(data, None if system is None else system.input_names() + system.output_names())
        for note in notes(data):
            print(f"idwb: note: {note}", file=sys.stderr)
    return data.select(outputs=getattr(args, "outputs", None), inputs=getattr(args, "inputs", None))


def compare_command(args) -> int:
    from ..fitting.compare import compare
    model = load_model(args.model)
    result = compare(build(model), _load_data(args, model), closed=args.closed)
    plots = result.plots(args.plots) if args.plots else []
    if args.json:
        print_json({**result.to_dict(), "plots": [str(p) for p in plots]})
    else:
        print(result)
        for p in plots:
            print(f"plot: {p}")
    return 0


def diagnose_command(args) -> int:
    from ..fitting.diagnose import diagnose
    executor = None if args.serial else (args.scheduler or "local")
    model = load_model(args.model)
    result = diagnose(model, _load_data(args, model), refit=args.refit, closed=args.closed,
                      executor=executor, progress=progress("ranking candidates"))
    if args.json:
        print_json(result.to_dict())
    else:
        print(result)
    return 0


def fit_command(args) -> int:
    from pathlib import Path

    from ..fitting.diagnose import fit
    from ..model.modelfile import save_model
    out = Path(args.out)          # checked before any work: new, in a writable folder
    if args.until_noise:
        return _loop(args, out)
    model = load_model(args.model)
    fitted, candidates = fit(model, _load_data(args, model), args.effect, closed=args.closed,
                             kinds=args.kinds, executor=None if args.serial else "local",
                             progress=progress("ranking candidates"))
    save_model(fitted, out)
    step = fitted.history[-1]
    if args.json:
        print_json({"out": str(out), "step": step, "effects": [c.to_dict() for c in candidates]})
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
                      executor=None if args.serial else "local", progress=progress("ranking candidates"),
                      on_step=None if args.json else print, on_model=write, time_limit_s=args.time_limit)
    save_model(result.model, out, replace_own=bool(written))
    if args.json:
        print_json({"out": str(out), **result.to_dict()})
    else:
        print(f"chi2 per point {result.chi2_before:.4g} -> {result.chi2_after:.4g}: {result.stopped}; "
              f"written to {out}")
    if args.plot:
        from ..plots import error_history
        error_history(result.model.history, args.plot)
    return 0


def identify_command(args) -> int:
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
        print_json({**result.to_dict(), "inputs": data.inputs, "outputs": data.outputs})
    else:
        print(result)
        if args.out:
            print(f"model written to {args.out}")
    unfitted = result.verdict.unfitted_inputs
    if unfitted:
        print(f"idwb identify: the model does not carry the responses to {', '.join(unfitted)}", file=sys.stderr)
        return 1
    return 0

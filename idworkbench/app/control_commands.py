"""The commands of control and reporting: synthesize, budget, observability, blend,
review, report, demo. Each takes the parsed arguments and returns the exit code; the
command line (:mod:`idworkbench.app.cli`) imports this module only when one of them
runs."""

from __future__ import annotations

from ..errors import ModelError
from ..model.modelfile import load_model
from ..system.signals import build
from .output import library_log, print_json, print_result, progress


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


def synthesize_command(args) -> int:
    from synthesis.export import export_controller
    with library_log("synthesis", quiet=args.quiet):
        result = _design(args)
    summary = result.to_dict()
    if args.export:
        summary["export"] = export_controller(result.design.controller, args.export, args.out, sample_rate=args.fs,
                                              prefix=args.prefix, summary=summary)
    print_result(args, summary, result)
    return 0 if result.succeeded else 1


def budget_command(args) -> int:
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
        print_json(budget.to_dict())
    else:
        print(budget)
    return 0


def observability_command(args) -> int:
    from ..analysis.observability import reachability
    result = reachability(build(load_model(args.model)))
    print_json(result.to_dict()) if args.json else print(result)
    return 0


def blend_command(args) -> int:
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
    print_result(args, summary, blend)
    if args.plot:
        blend.plot(args.plot)
    return 0


def review_command(args) -> int:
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
    print_json(review.to_dict()) if args.json else print(review)
    return 0


def report_command(args) -> int:
    from pathlib import Path

    from ..data.channelmap import channel_map
    from .report import standard_report
    out = Path(args.out)
    report = standard_report(args.kind, args.model, data=args.data, channel_map=channel_map(args.map), spec=args.spec,
                             input=args.input, output=args.output)
    print(f"report: {report.write(out).resolve()}")
    return 0


def demo_command(args) -> int:
    from pathlib import Path

    from .demo import run
    run(Path(args.out), progress=progress)
    return 0

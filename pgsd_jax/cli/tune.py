"""``pgsd tune``: a method's step size (and estimator options) by the grid procedure of
:mod:`pgsd_jax.experiments.procedures.tune`.

    pgsd tune [CONFIG] --method M [--grid NAME=V1,V2] [--seeds 5] [--steps T] [--factors -3..3]
              [--extend 2] [--rule region] [--margin 1] [--worse-tol 0] [--validate 20]
              [--seed S] [--set K=V] [--write] [--out DIR]

Prints every cell, the choice and the tuning cost (cells x seeds x steps simulator steps, wall
time).
"""

from __future__ import annotations

import textwrap

from pgsd_jax import estimators, files
from pgsd_jax.cli.common import add_config_arguments, check_out_dir, err, resolve_config
from pgsd_jax.experiments import config, provenance
from pgsd_jax.experiments.procedures import step_choice, tune, tune_record


def add_parser(sub) -> None:
    p = sub.add_parser(
        "tune", help="grid-search a method's step size (and options); pick the fastest stable"
    )
    add_config_arguments(
        p,
        steps_help="steps per run (default: the config's)",
        seeds_default=5,
        seeds_help="tuning seeds per cell (default 5)",
        set_help="override a config key",
    )
    p.add_argument("--method", required=True, help="the method to tune (an estimator)")
    p.add_argument(
        "--grid",
        action="append",
        default=[],
        metavar="NAME=V1,V2",
        help="estimator option values to try, e.g. --grid sigma=0.03,0.1 (repeatable)",
    )
    p.add_argument(
        "--factors",
        default="-3,-2,-1,0,1,2,3",
        help="exponents j of the step sizes alpha0 * 2^j (default -3..3)",
    )
    p.add_argument(
        "--extend", type=int, default=2, help="extensions of an edge optimum (default 2)"
    )
    p.add_argument(
        "--rule",
        choices=step_choice.RULES,
        default="region",
        help="choice rule: 'region' (at most 2^-margin times the top of the run of stable "
        "steps it lies in; default), 'octaves' (the same below the first unstable step only), "
        "'next' (one grid point below the first divergence), 'none'",
    )
    p.add_argument(
        "--margin",
        type=float,
        default=1.0,
        help="the 'octaves' and 'region' rules' margin in octaves (default 1)",
    )
    p.add_argument(
        "--validate",
        type=int,
        default=20,
        metavar="N",
        help="run the choice on N fresh validation seeds and back off an octave while one is "
        "unstable (default 20; 0: no validation)",
    )
    p.add_argument(
        "--worse-tol",
        type=float,
        default=0.0,
        help="a seed is unstable if it ends more than this fraction worse than alpha 0 "
        "(default 0: any amount worse)",
    )
    p.add_argument("--seed", type=int, help="root seed of the tuning seeds (default seed + 1000)")
    p.add_argument("--write", action="store_true", help="write the choice into the config file")
    p.add_argument(
        "--out",
        metavar="DIR",
        help="write the whole grid to DIR/tune.json (every step size: per-seed mean and final "
        "costs, stability; the choice, the rule, the cost, provenance), for `pgsd plot --tune`",
    )
    p.set_defaults(
        handler=run,
        kept_when_interrupted="the config file was not changed and no tune.json was written",
    )


def run(args) -> int:
    args.methods = args.method
    seeds, args.seeds = args.seeds, None  # tuning seeds, not the config's evaluation seeds
    path, cfg = resolve_config(args)
    args.seeds = seeds
    name = args.method
    if config.is_controller(name):
        raise ValueError(f"--method: {name} is a controller; it has no step size to tune")
    try:
        factors = [int(f) for f in args.factors.split(",")]
    except ValueError:
        raise ValueError(
            f"--factors: expected integers like -2,-1,0,1,2, got {args.factors!r}"
        ) from None
    tune.check_arguments(  # before anything compiles
        args.seeds, factors, args.rule, args.margin, args.validate, args.worse_tol, flags=True
    )
    out = check_out_dir(args.out) if args.out else None
    grid = tune.parse_grid(args.grid)
    estimators.make(name, **(cfg.method[name].options | {k: v[0] for k, v in grid.items()}))
    seed = cfg.seed + tune.TUNE_SEED_OFFSET if args.seed is None else args.seed
    res = tune.tune(
        cfg,
        name,
        grid,
        args.seeds,
        factors,
        args.extend,
        seed,
        progress_fn=err,
        rule=args.rule,
        margin=args.margin,
        worse_tol=args.worse_tol,
        validate=args.validate,
    )
    print(
        f"{'alpha':>12} {'options':<28} {'mean cost':>11} unstable (diverged or worse than alpha 0"
        + (f" by more than {args.worse_tol:g} of its cost)" if args.worse_tol else ")")
    )
    for alpha, options, score, bad, best in res["rows"]:
        shown = tune_record.format_options({k: options[k] for k in grid})
        mark = "  <- best of these options" if best else ""
        print(f"{alpha:12.5g} {shown:<28} {score:11.4e} {bad}/{args.seeds}{mark}")
    chosen = {"alpha": res["alpha"]} | {k: res["options"][k] for k in grid}
    print(f"chosen for {name}: {tune_record.format_options(chosen)} (mean cost {res['score']:.4e})")
    for options, stable, bad in res["edges"]:
        shown = tune_record.format_options({k: options[k] for k in grid}) or "alpha"
        if bad is None:
            print(f"edge ({shown}): no tuning seed was unstable at any step size tried")
        else:
            up_to = "no step size" if stable is None else f"{stable:.5g}"
            print(f"edge ({shown}): stable up to {up_to}, a seed unstable at {bad:.5g}")
    print(f"rule: {step_choice.describe_rule(res['rule'], res['margin'])}")
    for alpha, bad, mean in res["validation"]:
        print(
            f"validation ({args.validate} seeds): alpha {alpha:.5g}: {bad} unstable, "
            f"mean cost {mean:.4e}"
        )
    c = res["cost"]
    print(
        f"tuning cost: {c['cells']} cells x {c['seeds']} seeds x {c['steps']} steps = "
        f"{c['sim_steps']:.4g} simulator steps, {c['wall_s']:.1f} s wall ({c['calls']} compiled "
        "calls, compiles included)"
    )
    if out is not None:
        record = {k: v for k, v in res.items() if k not in ("rows", "edges")}
        record["edges"] = [
            {"options": o, "stable_to": a, "unstable_at": b} for o, a, b in res["edges"]
        ]
        record["seeds"], record["seed"], record["steps"] = args.seeds, seed, cfg.steps
        record["provenance"] = provenance.stamp(config=cfg.to_dict())
        files.save_json(out / "tune.json", record)
        print(f"wrote {out / 'tune.json'}")
    if args.write:
        command = f"pgsd tune {path} --method {name}" + "".join(f" --grid {g}" for g in args.grid)
        command += "".join(f" --set {item}" for item in args.set)  # e.g. the backend it ran on
        if args.worse_tol:
            command += f" --worse-tol {args.worse_tol:g}"
        if args.seeds != 5:
            command += f" --seeds {args.seeds}"
        if args.rule != "region" or args.margin != 1.0:
            command += f" --rule {args.rule}" + (
                f" --margin {args.margin:g}" if args.rule in ("octaves", "region") else ""
            )
        if args.validate != 20:
            command += f" --validate {args.validate}"
        grid_text = "; ".join(f"{k} in {{{', '.join(map(str, v))}}}" for k, v in grid.items())
        text = (
            f"`{command}` chose these: the lowest mean cost over {cfg.steps} steps, averaged "
            f"over {args.seeds} tuning seeds (root seed {seed}), among stable settings "
            f"({step_choice.describe_rule(args.rule, args.margin)}); step sizes "
            f"{cfg.method[name].alpha:g} * 2^j, j = {min(factors)}..{max(factors)}, extended "
            f"at an edge, the edge of stability located, then refined in quarter octaves"
            + (f"; {grid_text}" if grid_text else "")
            + (
                f"; then run on {args.validate} validation seeds (root seed "
                f"{seed + tune.TUNE_SEED_OFFSET}), "
                "backing off an octave while one was unstable: "
                + ", ".join(f"{a:.4g} ({b} unstable)" for a, b, _ in res["validation"])
                if args.validate
                else ""
            )
            + f". Mean cost of the choice: {res['score']:.3e}. Tuning cost: "
            f"{res['cost']['sim_steps']:.3g} simulator steps, {res['cost']['wall_s']:.0f} s."
        )
        comment = textwrap.wrap(text, 100 - len(tune_record.COMMENT))
        tune_record.write_method_table(path, name, chosen, comment)
        print(f"wrote [method.{name}] of {path}")
    return 0

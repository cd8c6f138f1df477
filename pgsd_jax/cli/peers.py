"""``pgsd peers``: the project's learners against brax's trainers at stated environment-step
budgets, every method tuned by one procedure and scored by the learner's evaluation
(:mod:`pgsd_jax.experiments.procedures.peers`).

    pgsd peers [CONFIG] [--methods pgsd,ars,ppo_linear] [--budget METHOD=STEPS ...]
               [--seeds N] [--method-seeds METHOD=N ...] [--set K=V] [--eval-keys 20]
               [--num-evals 11] [--checkpoints 12]
               [--fixed M,...] [--tune-seeds 1] [--tune-frac 1] [--factors -2,0,2]
               [--extend 2] [--rule region] [--margin 1] [--worse-tol 0] [--validate 0]
               [--alpha0 METHOD=V ...] [--grid METHOD.OPTION=V1,V2 ...]
               [--option METHOD.KEY=V ...] [--out DIR]

Writes DIR/peers.json (per method: budget in env steps, tuning cost in env steps and seconds,
final cost with its 95% CI over seeds, chosen hyperparameters, the tuning grid; provenance),
DIR/peers.npz (the curves) and DIR/peers.png (default DIR: runs/peers-<config name>); for a
task with a benchmark's own score (Gymnasium's, Playground's) also its scores file
(gym_scores.json, playground_scores.json) of every final linear policy.
brax is the optional [peers] extra.
"""

from __future__ import annotations

import time
from pathlib import Path

from pgsd_jax import files
from pgsd_jax.cli.common import add_config_arguments, check_out_dir, err, numbers, resolve_config
from pgsd_jax.experiments import provenance
from pgsd_jax.experiments.procedures import peers, step_choice, tune
from pgsd_jax.plotting import peers as peers_plot


def add_parser(sub) -> None:
    p = sub.add_parser(
        "peers", help="the learners against brax's ARS, PPO and APG: tuned and scored alike"
    )
    add_config_arguments(p, steps_help="executed steps of a learner's default budget")
    p.add_argument(
        "--methods",
        dest="peer_methods",
        metavar="M1,M2",
        help="comma-separated learners (estimators of the config) and brax trainers "
        f"({', '.join(peers.BRAX)}); default: the config's estimators, ars, ppo_linear",
    )
    p.add_argument(
        "--budget", action="append", default=[], metavar="METHOD=STEPS",
        help="environment steps per run of a method (repeatable, or comma-separated)",
    )  # fmt: skip
    p.add_argument(
        "--method-seeds", action="append", default=[], metavar="METHOD=N",
        help="a method's own number of final seeds (default --seeds / the config's)",
    )  # fmt: skip
    p.add_argument("--eval-keys", type=int, default=20, help="fixed evaluation keys (default 20)")
    p.add_argument("--num-evals", type=int, default=11, help="evaluations per brax run")
    p.add_argument("--checkpoints", type=int, default=12, help="log-spaced learner checkpoints")
    p.add_argument("--fixed", default="", help="methods run at their given settings, untuned")
    p.add_argument("--tune-seeds", type=int, default=1, help="tuning seeds per cell (default 1)")
    p.add_argument("--tune-frac", type=float, default=1.0, help="tuning budget / final budget")
    p.add_argument("--factors", default="-2,0,2", help="exponents j of alpha0 * 2^j")
    p.add_argument("--extend", type=int, default=2, help="extensions of an edge optimum")
    p.add_argument("--rule", choices=step_choice.RULES, default="region", help="the choice rule")
    p.add_argument("--margin", type=float, default=1.0, help="the rule's margin in octaves")
    p.add_argument("--worse-tol", type=float, default=0.0, help="as pgsd tune --worse-tol")
    p.add_argument("--validate", type=int, default=0, help="validation seeds (default 0)")
    p.add_argument(
        "--alpha0", action="append", default=[], metavar="METHOD=V",
        help="centre of a method's step-size grid (default: the config's alpha; brax: "
        "ars 0.12, ppo_* 1.2e-3, apg 0.1)",
    )  # fmt: skip
    p.add_argument(
        "--grid", action="append", default=[], metavar="METHOD.OPTION=V1,V2",
        help="option values tuned beside the step size (default for ars: "
        "exploration_noise_std=0.025,0.1)",
    )  # fmt: skip
    p.add_argument(
        "--option", action="append", default=[], metavar="METHOD.KEY=V",
        help="a brax trainer's fixed setting, e.g. apg.horizon=16 (repeatable)",
    )  # fmt: skip
    p.add_argument("--out", metavar="DIR", help="output directory (default runs/peers-<config>)")
    p.set_defaults(handler=run)


def _pairs(items, flag: str) -> dict:
    """['a=1,b=2', 'c=3'] -> {'a': '1', 'b': '2', 'c': '3'}."""
    out = {}
    for item in items:
        for part in item.split(","):
            if "=" not in part:
                raise ValueError(f"{flag}: expected METHOD=VALUE, got {part!r}")
            key, value = part.split("=", 1)
            out[key.strip()] = value.strip()
    return out


def _number(flag: str, key: str, text: str, kind=float):
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"{flag}: {key}: expected a number, got {text!r}") from None
    if kind is int:
        if not value.is_integer():
            raise ValueError(f"{flag}: {key}: expected an integer, got {text!r}")
        return int(value)
    return value


def _dotted(items, flag: str, many: bool) -> dict:
    """['ars.exploration_noise_std=0.025,0.1'] -> {'ars': {'exploration_noise_std': [...]}}
    (values as TOML reads them; one value unless ``many``)."""
    out: dict = {}
    for item in items:
        head = item.split("=", 1)[0]
        if "." not in head:
            raise ValueError(f"{flag}: expected METHOD.NAME=VALUE, got {item!r}")
        method, rest = item.split(".", 1)
        ((name, values),) = tune.parse_grid([rest]).items()
        if not many and len(values) != 1:
            raise ValueError(f"{flag}: expected one value for {method}.{name}, got {values}")
        out.setdefault(method, {})[name] = values if many else values[0]
    return out


def settings(args, cfg) -> peers.Settings:
    """The peers.Settings of the command line (ValueError naming the flag)."""
    if args.peer_methods is None:
        methods = [m for m in cfg.methods if peers.is_learner(cfg, m)] + ["ars", "ppo_linear"]
    else:
        methods = [m.strip() for m in args.peer_methods.split(",") if m.strip()]
    factors = tuple(numbers("--factors", args.factors))
    budgets = {
        k: _number("--budget", k, v, int) for k, v in _pairs(args.budget, "--budget").items()
    }
    alpha0 = {k: _number("--alpha0", k, v) for k, v in _pairs(args.alpha0, "--alpha0").items()}
    seeds = _pairs(args.method_seeds, "--method-seeds")
    seeds = {k: _number("--method-seeds", k, v, int) for k, v in seeds.items()}
    return peers.Settings(
        methods=tuple(methods),
        budgets=budgets,
        seeds=seeds,
        eval_keys=args.eval_keys,
        num_evals=args.num_evals,
        checkpoints=args.checkpoints,
        fixed=tuple(m.strip() for m in args.fixed.split(",") if m.strip()),
        tune_seeds=args.tune_seeds,
        tune_frac=args.tune_frac,
        factors=factors,
        extend=args.extend,
        rule=args.rule,
        margin=args.margin,
        worse_tol=args.worse_tol,
        validate=args.validate,
        alpha0=alpha0,
        grids=_dotted(args.grid, "--grid", many=True),
        options=_dotted(args.option, "--option", many=False),
    )


def run(args) -> int:
    path, cfg = resolve_config(args)
    s = settings(args, cfg)
    peers.check(cfg, s)  # before anything compiles
    out = check_out_dir(args.out if args.out else Path("runs") / f"peers-{path.stem}")
    begin = time.perf_counter()
    record, arrays = peers.run_peers(cfg, s, progress_fn=err)
    record["settings"] = s.to_dict()
    # the hash covers the experiment config and the peers settings alike
    record["provenance"] = provenance.stamp(config={**cfg.to_dict(), "peers": s.to_dict()})
    files.save_npz(out / "peers.npz", arrays)
    files.save_json(out / "peers.json", record)
    if "benchmark" in record:  # beside it, as `pgsd run` writes it beside results.npz
        files.save_json(out / record["benchmark"]["file"], record["benchmark"]["scores"])
    labels = {m: peers.LABELS.get(m, m) for m in s.methods}
    title = f"{cfg.task}: PGSD and peers, the same evaluation (95% CI over seeds)"
    peers_plot.plot(arrays, s.methods, out / "peers.png", labels, title)
    print(f"start: mean one-step cost {record['start_cost']:.4e}")
    for name, m in record["methods"].items():
        f, t = m["final_cost"], m["tuning"]
        tuned = (
            "not tuned"
            if t is None
            else f"tuning {t['env_steps']:.4g} env steps, {t['wall_s']:.1f} s"
        )
        print(
            f"{name}: {m['budget_env_steps']} env steps, final cost {f['mean']:.4e} (95% CI "
            f"{f['lo']:.4e}..{f['hi']:.4e}), {m['diverged']} of {m['seeds']} seeds diverged; "
            f"{tuned}; {m['hyperparameters']}"
        )
    for name, steps in record.get("to_target", {}).items():
        reached = "not reached" if steps is None else f"{steps} env steps"
        print(f"{name}: PGSD's final cost {record['target']:.4e}: {reached}")
    if "benchmark" in record:
        scores = record["benchmark"]["scores"]
        for name, sc in scores.get("methods", scores).items():  # Playground's are nested
            lo, hi = sc["ci"]
            print(f"{name}: the benchmark's return {sc['return']:.4g} (95% CI {lo:.4g}..{hi:.4g})")
        print(f"benchmark scores: {out / record['benchmark']['file']}")
    print(f"wrote {out}/peers.json, peers.npz, peers.png in {time.perf_counter() - begin:.1f} s")
    return 0

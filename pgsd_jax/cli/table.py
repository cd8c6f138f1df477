"""``pgsd table DIR [--where K=V]``: the summary table of a sweep's store (final cost mean,
95% CI, steps to the task's target, mean cost over the run, diverged seeds, wall time per cell).

``pgsd table DIR --aggregate [--by method] [--reps 2000] [--seed 0] [--figure PNG]``: scores
per task between the PD start (0) and the best method (1), then the interquartile mean with
stratified bootstrap CIs, the probability of improvement of every method over every other and
the performance profile figure (default DIR/performance_profile.png), over seeds and tasks
(pgsd_jax.analysis.aggregate, with rliable)."""

from __future__ import annotations

from pathlib import Path

from pgsd_jax.analysis import aggregate as agg
from pgsd_jax.experiments.sweeps import over_tasks, table


def add_parser(sub) -> None:
    p = sub.add_parser("table", help="summary table of a sweep's store")
    p.add_argument("store", help="store directory of `pgsd sweep`")
    p.add_argument("--where", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument(
        "--aggregate",
        action="store_true",
        help="IQM, probability of improvement and performance profile over seeds and tasks",
    )
    p.add_argument(
        "--by",
        default="method",
        metavar="KEYS",
        help="with --aggregate: the keys that name a method (default: method)",
    )
    p.add_argument(
        "--reps", type=int, default=agg.REPS, help="with --aggregate: bootstrap replicates"
    )
    p.add_argument(
        "--seed", type=int, default=0, help="with --aggregate: the bootstrap's random seed"
    )
    p.add_argument(
        "--figure",
        metavar="PNG",
        help="with --aggregate: where to write the performance profile "
        "(default: STORE/performance_profile.png)",
    )
    p.set_defaults(handler=run)


def run(args) -> int:
    where = table.parse_where(args.where)
    if not args.aggregate:
        print(table.table(args.store, where))
        return 0
    by = [k.strip() for k in args.by.split(",") if k.strip()]
    result = over_tasks.aggregate(args.store, where, by=by, reps=args.reps, seed=args.seed)
    print(over_tasks.aggregate_text(result))
    figure = Path(args.figure) if args.figure else Path(args.store) / "performance_profile.png"
    print(f"\nperformance profile: {over_tasks.profile_figure(result, figure)}")
    return 0

"""``pgsd table DIR [--where K=V]``: the summary table of a sweep's store (final cost mean,
95% CI, diverged seeds, wall time per cell)."""

from __future__ import annotations

from pgsd_jax.experiments import sweep_report


def add_parser(sub) -> None:
    p = sub.add_parser("table", help="summary table of a sweep's store")
    p.add_argument("store", help="store directory of `pgsd sweep`")
    p.add_argument("--where", action="append", default=[], metavar="KEY=VALUE")
    p.set_defaults(handler=run)


def run(args) -> int:
    print(sweep_report.table(args.store, sweep_report.parse_where(args.where)))
    return 0

"""``pgsd plot DIR [--by KEY,...] [--where K=V] [--out FILE] [--bin 20]``: learning curves with
95% CI bands from a sweep's store, a panel per task."""

from __future__ import annotations

from pathlib import Path

from pgsd_jax.experiments import sweep_report


def add_parser(sub) -> None:
    p = sub.add_parser("plot", help="learning curves (95%% CI) from a sweep's store")
    p.add_argument("store", help="store directory of `pgsd sweep`")
    p.add_argument("--by", help="comma-separated keys: one line per value, seeds pooled")
    p.add_argument("--where", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--out", help="figure file (default: STORE/curves.png)")
    p.add_argument("--bin", type=int, default=20, help="steps per bin of the curves")
    p.set_defaults(handler=run)


def run(args) -> int:
    by = [k.strip() for k in args.by.split(",") if k.strip()] if args.by else None
    out = Path(args.out) if args.out else Path(args.store) / "curves.png"
    path = sweep_report.curves(args.store, out, by, sweep_report.parse_where(args.where), args.bin)
    print(f"wrote {path}")
    return 0

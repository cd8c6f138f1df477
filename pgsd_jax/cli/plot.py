"""``pgsd plot DIR [--by KEY,...] [--where K=V] [--out FILE] [--bin 20]``: learning curves with
95% CI bands from a sweep's store, a panel per task.

``pgsd plot DIR --x KEY [--reference K=V] [--by KEY,...] [--where K=V] [--out FILE]``: final
cost and steps to target against a numeric key (e.g. ``scale.body_mass`` of a model-error
sweep), the cells without it as flat references, crossings with the reference printed
(pgsd_jax.experiments.sweeps.versus)."""

from __future__ import annotations

from pathlib import Path

from pgsd_jax.experiments.sweeps import table, versus


def add_parser(sub) -> None:
    p = sub.add_parser("plot", help="learning curves (95%% CI) from a sweep's store")
    p.add_argument("store", help="store directory of `pgsd sweep`")
    p.add_argument("--by", help="comma-separated keys: one line per value, seeds pooled")
    p.add_argument("--where", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--out", help="figure file (default: STORE/curves.png)")
    p.add_argument("--bin", type=int, default=20, help="steps per bin of the curves")
    p.add_argument("--x", metavar="KEY", help="plot final cost against this numeric key instead")
    p.add_argument(
        "--reference",
        action="append",
        metavar="KEY=VALUE",
        help="with --x: the reference cells for the crossings (default method=pgsd)",
    )
    p.set_defaults(handler=run)


def run(args) -> int:
    by = [k.strip() for k in args.by.split(",") if k.strip()] if args.by else None
    where = table.parse_where(args.where)
    if args.x:
        name = "versus_" + "".join(c if c.isalnum() else "_" for c in args.x) + ".png"
        out = Path(args.out) if args.out else Path(args.store) / name
        path, data = versus.figure(args.store, args.x, out, where, by, args.reference)
        print(versus.text(data))
        print(f"wrote {path}")
        return 0
    out = Path(args.out) if args.out else Path(args.store) / "curves.png"
    path = table.curves(args.store, out, by, where, args.bin)
    print(f"wrote {path}")
    return 0

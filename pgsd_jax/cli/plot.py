"""``pgsd plot --tune DIR [--tune DIR ...] [--out FILE]``: final cost against the step size for
several methods on one axis, from ``pgsd tune --out DIR`` grids (``DIR/tune.json``), with 95%
CIs over the tuning seeds and each method's chosen step marked; prints whether the ranking of
the methods at their chosen steps holds over their whole stable ranges.

``pgsd plot DIR [--by KEY,...] [--where K=V] [--out FILE] [--bin 20]``: learning curves with
95% CI bands from a sweep's store, a panel per task.

``pgsd plot DIR --x KEY [--reference K=V] [--by KEY,...] [--where K=V] [--out FILE]``: final
cost and steps to target against a numeric key (e.g. ``scale.body_mass`` of a model-error
sweep), the cells without it as flat references, crossings with the reference printed
(pgsd_jax.experiments.sweeps.versus)."""

from __future__ import annotations

import json
from pathlib import Path

from pgsd_jax.experiments.procedures import tune_record
from pgsd_jax.experiments.sweeps import table, versus
from pgsd_jax.plotting.step_sizes import step_size_figure
from pgsd_jax.plotting.sweeps import save


def add_parser(sub) -> None:
    p = sub.add_parser(
        "plot", help="learning curves (95%% CI) from a sweep's store; step sizes from tune grids"
    )
    p.add_argument("store", nargs="?", help="store directory of `pgsd sweep`")
    p.add_argument(
        "--tune",
        action="append",
        default=[],
        metavar="DIR",
        help="a `pgsd tune --out DIR` grid (repeatable): final cost against step size",
    )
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
    if args.tune:
        return _step_sizes(args)
    if args.store is None:
        raise ValueError("store: expected a store directory of `pgsd sweep` (or --tune DIR)")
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


def _step_sizes(args) -> int:
    curves = []
    for folder in args.tune:
        path = Path(folder) / "tune.json"
        if not path.is_file():
            raise ValueError(f"--tune: no tune.json in {folder} (write it with pgsd tune --out)")
        curves.append(tune_record.grid_curve(json.loads(path.read_text())))
    out = Path(args.out) if args.out else Path(args.tune[0]).parent / "step_sizes.png"
    rank = tune_record.ranking(curves)
    fig = step_size_figure(curves, title="final cost against step size (tuning seeds)")
    save(fig, out)
    for name in rank["order"]:
        best, worst = rank["stable_range"][name]
        print(
            f"{name}: {rank['chosen'][name]:.4g} at its chosen step; over its stable steps "
            f"{best:.4g} to {worst:.4g}"
        )
    for pair, holds in rank["holds"].items():
        where = "holds over the whole stable ranges" if holds else "at the chosen points only"
        print(f"{pair}: {where}")
    print(f"wrote {out}")
    return 0

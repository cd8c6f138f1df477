"""``pgsd varied-systems``: systems that differ across seeds. Every seed learns on its own draw
of the task's parameters (each field times U(lo, hi)); the model gradient differentiates the
nominal system, the exact gradient each seed's true one, PGSD neither
(:mod:`pgsd_jax.experiments.procedures.systems`).

    pgsd varied-systems [CONFIG] [--vary FIELD=LO,HI ...] [--methods pgsd,model,exact]
                        [--seeds 20] [--steps T] [--set K=V] [--out DIR] [--quiet]

Default: every body's mass and inertia times U(0.8, 1.25), one draw per field and seed. Step
sizes from the config's [method.NAME] tables ([method.model] defaults to [method.exact]'s).
Prints, per method, the final cost (mean over the last pass of each seed: mean, 95% CI, sd,
min..max over the seeds that did not diverge) and the diverged seeds, and the initial policy's
cost on the same systems; writes varied_systems.json (those numbers, with provenance) and
varied_systems.npz (final (methods, seeds), pd (seeds,), factor_FIELD (seeds,)) into --out
(default runs/<config name>_varied_systems).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pgsd_jax import files
from pgsd_jax.cli.common import add_config_arguments, check_out_dir, err, resolve_config
from pgsd_jax.experiments import provenance
from pgsd_jax.experiments.procedures import systems


def add_parser(sub) -> None:
    p = sub.add_parser(
        "varied-systems",
        help="every seed learns on its own draw of the task's parameters (masses, inertias, "
        "...): PGSD, the nominal model's gradient and the exact one",
    )
    add_config_arguments(p, seeds_default=20)
    p.add_argument(
        "--vary",
        action="append",
        metavar="FIELD=LO,HI",
        help="a field's factor range (repeatable; default body_mass=0.8,1.25 and "
        "body_inertia=0.8,1.25)",
    )
    p.add_argument(
        "--methods", default="pgsd,model,exact", help="methods to learn with (pgsd,model,exact)"
    )
    p.add_argument("--out", help="output directory (default: runs/<config name>_varied_systems)")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.set_defaults(handler=run)


def run(args) -> int:
    names = [m.strip() for m in args.methods.split(",") if m.strip()]
    methods, args.methods = args.methods, None  # the config's methods stay; these are learned
    path, cfg = resolve_config(args)
    args.methods = methods
    out = check_out_dir(args.out or Path("runs") / f"{path.stem}_varied_systems")
    ranges = systems.parse_ranges(args.vary) if args.vary else dict(systems.DEFAULT_RANGES)
    if not names:
        raise ValueError(f"--methods: expected at least one method name, got {methods!r}")
    for name in names:
        systems.method_for(cfg, name)

    def progress(name: str, seconds: float) -> None:
        if not args.quiet:
            err(f"[{cfg.task}] varied-systems: {name} learned in {seconds:.1f} s")

    r = systems.run(cfg, ranges, names, progress)
    spans = ", ".join(f"{k} x U({lo:g}, {hi:g})" for k, (lo, hi) in r["ranges"].items())
    print(
        f"{cfg.task}: {cfg.seeds} seeds, each its own system ({spans}); {cfg.steps} steps; "
        f"final cost = mean over the last {r['last']} steps"
    )
    print(
        f"{'method':<10} {'alpha':>10} {'final mean [95% CI]':<40} {'sd':>9} "
        f"{'min..max':<22} diverged  wall"
    )
    for name, row in r["rows"].items():
        mean, lo, hi = row["mean_ci"]
        alpha = "-" if row["alpha"] is None else f"{row['alpha']:.4g}"
        wall = "-" if row["wall_s"] is None else f"{row['wall_s']:.0f} s"
        ci = f"{mean:.4g} [{lo:.4g}, {hi:.4g}]"
        spread = f"{row['min']:.4g}..{row['max']:.4g}"
        print(
            f"{name:<10} {alpha:>10} {ci:<40} {row['sd']:9.3g} {spread:<22} "
            f"{row['diverged']:>8}  {wall}"
        )
    files.save_npz(
        out / "varied_systems.npz",
        {
            "methods": np.array(names),
            "final": np.stack([r["final"][n] for n in names]),
            "pd": r["pd"],
            **{f"factor_{k}": v for k, v in r["factors"].items()},
        },
    )
    record = {
        "task": cfg.task,
        "seeds": cfg.seeds,
        "steps": cfg.steps,
        "last_steps": r["last"],
        "ranges": {k: list(v) for k, v in r["ranges"].items()},
        "rows": r["rows"],
        "provenance": provenance.stamp(config=cfg.to_dict()),
    }
    files.save_json(out / "varied_systems.json", files.json_safe(record))
    print(f"wrote {out}/varied_systems.json, varied_systems.npz")
    return 0

"""``pgsd theorem1``: Theorem 1's second half on a ``pgsd compare`` run's D: PGSD, the exact
gradient and the exact gradient of the D-scaled cost Q/D learned on the same seeds
(:mod:`pgsd_jax.experiments.procedures.theorem1`).

    pgsd theorem1 [CONFIG] --compare DIR [--scales 0.5,1,2] [--seeds N] [--steps T]
                  [--set K=V] [--out DIR] [--quiet]

Writes theorem1.json (the numbers, with provenance), theorem1.md (the table it prints),
theorem1_results.npz (each run's RUN_cost (seeds, T), diverged seeds NaN, and RUN_diverged) and
theorem1.png (the learning curves, 95% CI) into --out (default: the --compare directory).
"""

from __future__ import annotations

import sys
from pathlib import Path

from pgsd_jax import files
from pgsd_jax.cli.common import add_config_arguments, check_out_dir, err, resolve_config
from pgsd_jax.experiments import provenance
from pgsd_jax.experiments.procedures import theorem1
from pgsd_jax.plotting import sweeps


def add_parser(sub) -> None:
    p = sub.add_parser(
        "theorem1",
        help="Theorem 1's second half: PGSD, exact, and exact on the D-scaled cost Q/D (D from "
        "a `pgsd compare` run), learned on the same seeds",
    )
    add_config_arguments(p, steps_help="simulator steps of each run (default: the config's)")
    p.add_argument(
        "--compare", required=True, metavar="DIR", help="a `pgsd compare --out DIR` directory"
    )
    p.add_argument(
        "--scales",
        default="0.5,1,2",
        help="step sizes of exact on Q/D, as factors of PGSD's (default 0.5,1,2)",
    )
    p.add_argument("--out", help="output directory (default: the --compare directory)")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.set_defaults(handler=run, methods=None)


def run(args) -> int:
    path, cfg = resolve_config(args)
    out = check_out_dir(args.out or args.compare)
    scales = theorem1.check_scales([s for s in args.scales.split(",") if s.strip()])
    compare = theorem1.load_compare(args.compare)
    theorem1.check(cfg, compare)

    def progress(name: str, seconds: float) -> None:
        if not args.quiet:
            err(f"[{cfg.task}] theorem1: {name} learned in {seconds:.1f} s")

    results, summary = theorem1.run(cfg, compare, scales, progress)
    header = (
        f"# Theorem 1, second half: {cfg.task}, {cfg.seeds} seeds, {cfg.steps} steps\n\n"
        f"Config `{path}`; D, kappa(D) and epsilon from `{args.compare}/compare.npz`; "
        f"`pgsd theorem1 {' '.join(sys.argv[2:])}`."
    )
    text = theorem1.report(summary, header)
    files.save_npz(out / "theorem1_results.npz", results)
    files.write_atomic(out / "theorem1.md", text.encode())
    record = {**summary, "task": cfg.task, "seeds": cfg.seeds, "steps": cfg.steps}
    record["provenance"] = provenance.stamp(config=cfg.to_dict())
    files.save_json(out / "theorem1.json", record)
    lines = {
        name: (results[f"{name}_cost"], results[f"{name}_diverged"]) for name in summary["runs"]
    }
    title = f"{cfg.task}: J_Q of PGSD, exact, and exact on the D-scaled cost (95% CI)"
    fig = sweeps.curves_figure({cfg.task: {"lines": lines}}, title=title)
    sweeps.save(fig, Path(out) / "theorem1.png")
    print(text, end="")
    print(f"wrote {out}/theorem1.json, theorem1.md, theorem1_results.npz, theorem1.png")
    return 0

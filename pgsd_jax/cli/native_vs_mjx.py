"""``pgsd native-vs-mjx``: PGSD on native MuJoCo C (trace API, ask/tell) against the jitted
learner on MJX (or the config's JAX backend): the same seeds, the same noise
(:mod:`pgsd_jax.experiments.procedures.native_vs_mjx`).

    pgsd native-vs-mjx [CONFIG] [--seeds N] [--steps T] [--bin 100] [--set K=V] [--out DIR]

Writes results.npz (SIDE_cost, SIDE_theta, SIDE_diverged as ``pgsd run`` lays them out, for
``mjx`` and ``native``), summary.json (the agreement, with provenance) and curves.png into
--out (default runs/<config name>_native_vs_mjx), and prints the agreement: whether each
curve's mean lies inside the other's 95% CI in every bin.
"""

from __future__ import annotations

from pathlib import Path

from pgsd_jax import files
from pgsd_jax.cli.common import add_config_arguments, check_out_dir, resolve_config
from pgsd_jax.experiments import provenance
from pgsd_jax.experiments.procedures import native_vs_mjx
from pgsd_jax.plotting import sweeps


def add_parser(sub) -> None:
    p = sub.add_parser(
        "native-vs-mjx",
        help="PGSD on native MuJoCo C (a Python loop around mj_step) against the jitted MJX "
        "learner, same seeds and noise",
    )
    add_config_arguments(p)
    p.add_argument("--bin", type=int, default=100, help="steps per bin of the CI check (100)")
    p.add_argument("--out", help="output directory (default: runs/<config name>_native_vs_mjx)")
    p.set_defaults(handler=run, methods="pgsd")  # both sides learn with PGSD


def run(args) -> int:
    path, cfg = resolve_config(args)
    out = check_out_dir(args.out or Path("runs") / f"{path.stem}_native_vs_mjx")
    native_vs_mjx.check(cfg, args.bin)
    results, info = native_vs_mjx.run(cfg)
    sides = info["sides"]
    summary = native_vs_mjx.agreement(results, args.bin, sides)
    record = {
        "task": cfg.task,
        "seeds": cfg.seeds,
        "steps": cfg.steps,
        "bin": args.bin,
        **info,
        **summary,
        "provenance": provenance.stamp(config=cfg.to_dict()),
    }
    files.save_npz(out / "results.npz", results)
    files.save_json(out / "summary.json", files.json_safe(record))
    lines = {s: (results[f"{s}_cost"], results[f"{s}_diverged"]) for s in sides}
    title = f"{cfg.task}: PGSD on {sides[0]} vs native MuJoCo, 95% CI over {cfg.seeds} seeds"
    fig = sweeps.curves_figure({cfg.task: {"lines": lines}}, bin=args.bin, title=title)
    sweeps.save(fig, out / "curves.png")
    a, b = sides
    inside_a, inside_b = summary["a_in_b_ci"], summary["b_in_a_ci"]
    print(
        f"{cfg.task}: PGSD at alpha {info['alpha']:g}, {cfg.seeds} seeds x {cfg.steps} steps; "
        f"{a} {info['jitted_wall_s']:.1f} s (compiling included), native "
        f"{info['native_wall_s']:.1f} s (all seeds)"
    )
    print(f"{a} mean inside the {b} 95% CI in {inside_a[0]}/{inside_a[1]} bins of {args.bin}")
    print(f"{b} mean inside the {a} 95% CI in {inside_b[0]}/{inside_b[1]} bins")
    print(
        f"per-step cost, relative difference: median {summary['median_rel_diff_per_step']:.2e}, "
        f"max {summary['max_rel_diff_per_step']:.2e}; final theta, largest difference "
        f"{summary['max_abs_diff_theta']:.2e}"
    )
    for side, (mean, lo, hi) in summary["mean_cost_last"].items():
        print(
            f"{side}: mean cost over the last {summary['last_steps']} steps {mean:.4e} "
            f"[{lo:.4e}, {hi:.4e}], {summary['diverged'][side]} seeds diverged"
        )
    print(f"wrote {out}/results.npz, summary.json, curves.png")
    return 0

"""``pgsd s-robustness``: PGSD learned with many wrong S at once (entries flipped, zeroed, added;
one at a time and k at a time), final cost against the number of wrong entries
(:mod:`pgsd_jax.experiments.procedures.s_robustness`).

    pgsd s-robustness [CONFIG] [--seeds 10] [--steps T] [--draws 5] [--method pgsd]
                      [--set K=V] [--out DIR]

Writes s_robustness.json (the numbers, with provenance), s_robustness.npz (final (V, seeds),
diverged, S_stack, kind, n_wrong, entry) and s_robustness.png into --out (default
runs/<config name>_s_robustness).
"""

from __future__ import annotations

from pathlib import Path

from pgsd_jax import files
from pgsd_jax.analysis import robustness
from pgsd_jax.cli.common import add_config_arguments, check_out_dir, resolve_config
from pgsd_jax.experiments import provenance
from pgsd_jax.experiments.procedures import s_robustness
from pgsd_jax.plotting import sweeps, wrong_s


def add_parser(sub) -> None:
    p = sub.add_parser(
        "s-robustness",
        help="learn with S variants (entries flipped, zeroed, added) in one compiled call; final "
        "cost against the number of wrong entries",
    )
    add_config_arguments(p, seeds_default=10)
    p.add_argument("--draws", type=int, default=5, help="random variants per number wrong (5)")
    p.add_argument("--method", default="pgsd", help="the config's method to learn with (pgsd)")
    p.add_argument("--out", help="output directory (default: runs/<config name>_s_robustness)")
    p.set_defaults(handler=run, methods=None)


def run(args) -> int:
    path, cfg = resolve_config(args)
    out = check_out_dir(args.out or Path("runs") / f"{path.stem}_s_robustness")
    s_robustness.check(cfg, args.method, args.draws)
    arrays = s_robustness.run(cfg, args.method, args.draws)
    summary = robustness.summarise(
        arrays["final"], arrays["diverged"], arrays["kind"], arrays["n_wrong"]
    )
    record = s_robustness.record(arrays, summary)
    record["provenance"] = provenance.stamp(config=cfg.to_dict())
    files.save_npz(out / "s_robustness.npz", arrays)
    files.save_json(out / "s_robustness.json", record)
    labels = {k: record[k] for k in ("task", "seeds", "steps", "n_cells")}
    fig = wrong_s.figure(
        summary,
        arrays["kind"],
        arrays["n_wrong"],
        record["pd_cost"],
        labels | {"last": record["last_steps"]},
    )
    sweeps.save(fig, out / "s_robustness.png")
    print(
        f"{cfg.task}: {record['variants']} variants of S x {cfg.seeds} seeds x {cfg.steps} steps "
        f"({args.method}) in {record['wall_s']:.1f} s; final cost = mean one-step cost over the "
        f"last {record['last_steps']} steps"
    )
    mean, lo, hi = summary["original"]
    print(f"task's S: final cost {mean:.3e} [{lo:.3e}, {hi:.3e}], initial {record['pd_cost']:.3e}")
    for v in record["one_at_a_time"]:
        cost = "all diverged" if v["final_mean"] is None else f"{v['final_mean']:.3e}"
        print(f"  {v['entry']:<16} ({v['kind']}): {cost}, {v['diverged']} of {cfg.seeds} diverged")
    for v in record["random"]:
        med = "n/a" if v["median_final"] is None else f"{v['median_final']:.3e}"
        print(
            f"  random, {v['n_wrong']} wrong: median final cost {med}, diverged "
            f"{v['diverged_fraction']:.0%}"
        )
    print(f"wrote {out}/s_robustness.json, s_robustness.npz, s_robustness.png")
    return 0

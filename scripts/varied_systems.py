"""Systems that differ across seeds: every seed learns on its own draw of the task's parameters,
the model gradient with the nominal model, the exact gradient with each seed's true one.

    python scripts/varied_systems.py [CONFIG] [--vary FIELD=LO,HI ...] [--methods pgsd,model,exact]
                                     [--seeds 20] [--steps T] [--out DIR]

Default: the arm, every body's mass and inertia times U(0.8, 1.25) (one draw per field and seed,
pgsd_jax.experiments.procedures.systems). Step sizes from the config's [method.NAME] tables
([method.model]
defaults to [method.exact]'s). Prints, per method, the final cost (mean over the last pass of
each seed: mean, 95% CI, standard deviation, min..max over seeds) and the diverged seeds, and the
PD start's cost on the same systems; writes DIR/varied_systems.npz (final (methods, seeds),
factors per field).
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np

from pgsd_jax import files, stats
from pgsd_jax.experiments import config, experiment
from pgsd_jax.experiments.procedures import systems
from pgsd_jax.learning import evaluation


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("config", nargs="?", default=str(config.default_config_path()))
    p.add_argument(
        "--vary",
        action="append",
        metavar="FIELD=LO,HI",
        help="a field's factor range (repeatable; default body_mass and body_inertia 0.8,1.25)",
    )
    p.add_argument("--methods", default="pgsd,model,exact")
    p.add_argument("--seeds", type=int, default=20)
    p.add_argument("--steps", type=int, help="default: the config's")
    p.add_argument("--out", help="default: runs/<config name>_varied_systems")
    args = p.parse_args(argv)
    overrides = [f"seeds={args.seeds}"] + ([f"steps={args.steps}"] if args.steps else [])
    cfg = config.load(args.config, tuple(overrides))
    problem = experiment.build_problem(cfg)
    ranges = {}
    for item in args.vary or ["body_mass=0.8,1.25", "body_inertia=0.8,1.25"]:
        name, _, text = item.partition("=")
        try:
            ranges[name.strip()] = tuple(float(v) for v in text.split(","))
        except ValueError:
            raise SystemExit(f"--vary: expected FIELD=LO,HI, got {item!r}") from None
    ranges = systems.check_ranges(problem, ranges)
    keys = experiment.seed_keys(cfg)
    factors = systems.draw(keys, ranges)
    last = min(cfg.steps, experiment.eval_steps(cfg))
    names = [m.strip() for m in args.methods.split(",") if m.strip()]
    finals, lines = {}, []
    for name in names:
        method = cfg.method.get(name)
        if method is None and name == "model" and "exact" in cfg.method:
            method = dataclasses.replace(cfg.method["exact"], name="model", options={})
        if method is None:
            raise SystemExit(f"--methods: no [method.{name}] in {args.config}")
        start = time.perf_counter()
        res = systems.learn(problem, method, keys, cfg.steps, factors)
        cost = np.array(res.cost, np.float64)
        cost[np.asarray(res.diverged)] = np.nan
        finals[name] = cost[:, -last:].mean(axis=1)
        lines.append(_line(name, finals[name], time.perf_counter() - start, method.alpha))
    theta0 = np.broadcast_to(problem.theta0, (cfg.seeds,) + problem.theta0.shape)
    pd = [
        float(
            evaluation.evaluate(
                systems.seed_problem(problem, {k: v[i] for k, v in factors.items()}),
                theta0[i : i + 1],
                keys[i : i + 1],
                last,
            )[0][0]
        )
        for i in range(cfg.seeds)
    ]
    lines.append(_line("PD start", np.asarray(pd), 0.0, None))
    spans = ", ".join(f"{k} x U({lo:g}, {hi:g})" for k, (lo, hi) in ranges.items())
    print(
        f"{cfg.task}: {cfg.seeds} seeds, each its own system ({spans}); {cfg.steps} steps; "
        f"final cost = mean over the last {last} steps"
    )
    print(
        f"{'method':<10} {'alpha':>10} {'final mean [95% CI]':<32} {'sd':>9} "
        f"{'min..max':<22} diverged  wall"
    )
    print("\n".join(lines))
    out = Path(args.out or f"runs/{Path(args.config).stem}_varied_systems")
    files.save_npz(
        out / "varied_systems.npz",
        {
            "methods": np.array(names),
            "final": np.stack([finals[n] for n in names]),
            "pd": np.asarray(pd),
            **{f"factor_{k}": np.asarray(v) for k, v in factors.items()},
        },
    )
    print(f"wrote {out / 'varied_systems.npz'}")
    return 0


def _line(name, final, wall, alpha) -> str:
    ok = final[np.isfinite(final)]
    mean, lo, hi = stats.mean_ci(ok) if ok.size else (np.nan,) * 3
    a = "-" if alpha is None else f"{alpha:.4g}"
    spread = f"{ok.min():.4g}..{ok.max():.4g}" if ok.size else "n/a"
    return (
        f"{name:<10} {a:>10} {mean:.4g} [{lo:.4g}, {hi:.4g}]".ljust(55)
        + f" {np.std(ok):9.3g} {spread:<22} {int(np.sum(~np.isfinite(final))):>8}  "
        f"{wall:.0f} s"
    )


if __name__ == "__main__":
    raise SystemExit(main())

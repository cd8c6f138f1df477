"""PGSD against brax's APG on the arm, in one run: cost reached, simulator steps and wall time.

    python scripts/apg_vs_pgsd.py [CONFIG] [--seeds 20] [--steps 2000] [--apg-seeds 2]
        [--apg-updates 320] [--apg-lr 0.03,0.1] [--horizon 32] [--num-envs 1] [--out DIR]

Both learn the same policy class (a = theta^T phi, from the PD theta0) on the same MJX arm with
the same cost and noise. PGSD: the online learner of configs/arm.toml (H = 5, SGD), one learner
per seed. APG: brax's trainer through :mod:`pgsd_jax.interop.apg`, one per seed and learning rate.
Every learned theta is scored the same way: the mean one-step cost of one pass of the path
(500 steps) from the start, over the same evaluation keys (``evaluation.evaluate``).
Writes DIR/results.npz, DIR/summary.json and DIR/apg_vs_pgsd.png.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax
import numpy as np

from pgsd_jax import files, stats
from pgsd_jax.experiments import config, experiment, runtime
from pgsd_jax.interop.apg import run_apg
from pgsd_jax.learning import evaluation
from pgsd_jax.learning.learn import make_learner


def timed(fn):
    start = time.perf_counter()
    out = jax.block_until_ready(fn())
    return out, time.perf_counter() - start


def ci(x) -> list[float]:
    m, lo, hi = stats.mean_ci(np.asarray(x, np.float64))
    return [float(m), float(lo), float(hi)]


def plot(out: Path) -> Path:
    """Cost against simulator steps and against wall time, from results.npz."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    r = files.load_npz(out / "results.npz")
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    m, lo, hi = stats.mean_ci(r["pgsd_cost"])
    for ax, x in ((a, r["pgsd_steps"]), (b, r["pgsd_wall"])):
        (line,) = ax.plot(x, m, "o-", ms=3, label=f"PGSD ({r['pgsd_cost'].shape[0]} seeds)")
        ax.fill_between(x, lo, hi, color=line.get_color(), alpha=0.25, lw=0)
    for lr in r["apg_lrs"]:
        c = r[f"apg_{lr:g}_cost"]
        m, lo, hi = stats.mean_ci(c)
        for ax, x in ((a, r[f"apg_{lr:g}_steps"]), (b, r[f"apg_{lr:g}_train_s"].mean(0))):
            (line,) = ax.plot(x, m, "s-", ms=3, label=f"APG lr={lr:g} ({c.shape[0]} seeds)")
            ax.fill_between(x, lo, hi, color=line.get_color(), alpha=0.2, lw=0)
    for ax, xl in ((a, "simulator steps (per learner)"), (b, "wall time (s), compile included")):
        ax.axhline(r["pd_cost"].mean(), color="gray", ls="--", lw=1, label="initial PD")
        ax.set_xlabel(xl)
        ax.set_xscale("symlog", linthresh=10)
        ax.set_yscale("log")
        ax.grid(True, which="both", alpha=0.3)
    for ax in (a, b):
        ax.set_xlim(0, None)
    a.set_ylabel("mean one-step cost of a 500-step evaluation pass")
    a.legend(fontsize=8)
    fig.suptitle("arm: PGSD vs brax APG, same policy class, cost and noise (95% CI)")
    fig.tight_layout()
    fig.savefig(out / "apg_vs_pgsd.png", dpi=120)
    plt.close(fig)
    return out / "apg_vs_pgsd.png"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("config", nargs="?", default=str(config.default_config_path()))
    p.add_argument("--seeds", type=int, default=20)
    p.add_argument("--steps", type=int, default=2000)
    p.add_argument("--every", type=int, default=40, help="PGSD updates between evaluations")
    p.add_argument("--apg-seeds", type=int, default=2)
    p.add_argument("--apg-updates", type=int, default=320)
    p.add_argument("--apg-lr", default="0.03,0.1")
    p.add_argument("--horizon", type=int, default=32)
    p.add_argument("--num-envs", type=int, default=1)
    p.add_argument("--out", default="runs/apg_vs_pgsd")
    args = p.parse_args(argv)
    out = Path(args.out)
    # Each APG call builds new closures: the persistent cache (the pgsd command's,
    # PGSD_CACHE_DIR) lets later seeds reuse compiles.
    runtime.use_cache(min_compile_s=1.0)
    raw = config.load_raw(args.config)
    raw.update(methods=["pgsd"], seeds=args.seeds, steps=args.steps)
    cfg = config.from_dict(raw)
    problem = experiment.build_problem(cfg)
    period = experiment.eval_steps(cfg)
    eval_keys = jax.random.split(jax.random.PRNGKey(cfg.seed + 1), 20)

    def score(thetas):  # (N, k, m) -> (N,) mean one-step cost over the evaluation keys
        def one(theta):
            th = np.broadcast_to(theta, (len(eval_keys), *theta.shape))
            return float(np.mean(evaluation.evaluate(problem, th, eval_keys, period)[0]))

        return np.array([one(t) for t in np.asarray(thetas)])

    # PGSD: first call (compile included), then a steady call; one seed alone and all seeds.
    estimator, optimizer = cfg.method["pgsd"].make()
    n_updates = cfg.steps // problem.H
    learner = make_learner(estimator, optimizer, n_updates)
    keys = experiment.seed_keys(cfg)
    run_all = jax.jit(jax.vmap(learner.run, in_axes=(0, None)))
    run_one = jax.jit(learner.run)
    res, all_first = timed(lambda: run_all(keys, problem))
    _, all_steady = timed(lambda: run_all(keys, problem))
    _, one_first = timed(lambda: run_one(keys[0], problem))
    _, one_steady = timed(lambda: run_one(keys[0], problem))
    checkpoints = np.arange(args.every - 1, n_updates, args.every)
    hist = np.asarray(res.theta_hist)  # (seeds, U, k, m)
    pd_cost = score(problem.theta0[None])
    pgsd_cost = np.stack(
        [np.full(cfg.seeds, pd_cost[0])] + [score(hist[:, j]) for j in checkpoints], axis=1
    )
    pgsd_steps = np.concatenate([[0], (checkpoints + 1) * problem.H])
    results = {
        "pd_cost": pd_cost,
        "pgsd_steps": pgsd_steps,
        "pgsd_cost": pgsd_cost,
        "pgsd_wall": pgsd_steps / cfg.steps * one_steady
        + (pgsd_steps > 0) * (one_first - one_steady),
    }
    summary = {
        "pd_cost": float(pd_cost[0]),
        "pgsd": {
            "alpha": cfg.method["pgsd"].alpha,
            "H": problem.H,
            "seeds": cfg.seeds,
            "steps_per_learner": cfg.steps,
            "final_cost_mean_ci": ci(pgsd_cost[:, -1]),
            "diverged": int(np.sum(res.diverged)),
            "wall_s_one_seed": {"first_call": round(one_first, 2), "steady": round(one_steady, 3)},
            "wall_s_all_seeds_vmapped": {
                "first_call": round(all_first, 2),
                "steady": round(all_steady, 3),
            },
        },
        "apg": {},
    }
    lrs = [float(x) for x in args.apg_lr.split(",")]
    results["apg_lrs"] = np.array(lrs)
    for lr in lrs:
        runs = [
            run_apg(
                problem,
                seed,
                args.apg_updates,
                learning_rate=lr,
                horizon=args.horizon,
                num_envs=args.num_envs,
            )
            for seed in range(args.apg_seeds)
        ]
        final = score(np.stack([r.theta for r in runs]))
        results[f"apg_{lr:g}_steps"] = runs[0].steps
        results[f"apg_{lr:g}_cost"] = np.stack([r.cost for r in runs])
        results[f"apg_{lr:g}_train_s"] = np.stack([r.train_s for r in runs])
        results[f"apg_{lr:g}_final"] = final
        steps_needed = None
        target = summary["pgsd"]["final_cost_mean_ci"][0]
        reached = np.flatnonzero(np.stack([r.cost for r in runs]).mean(0) <= target)
        if reached.size:
            steps_needed = int(runs[0].steps[reached[0]])
        summary["apg"][f"{lr:g}"] = {
            "seeds": args.apg_seeds,
            "updates": args.apg_updates,
            "horizon": args.horizon,
            "num_envs": args.num_envs,
            "steps_per_learner": int(args.apg_updates * args.horizon * args.num_envs),
            "final_cost_mean_ci": ci(final),
            f"cost_at_{cfg.steps}_steps_brax_eval": (
                float(np.interp(cfg.steps, runs[0].steps, np.stack([r.cost for r in runs]).mean(0)))
                if runs[0].steps[-1] >= cfg.steps
                else None
            ),
            "steps_to_reach_pgsd_final_cost": steps_needed,
            "train_wall_s": [round(float(r.train_s[-1]), 2) for r in runs],
            "total_wall_s_with_evals": [round(r.total_s, 2) for r in runs],
        }
        files.save_npz(out / "results.npz", results)
        files.save_json(out / "summary.json", summary)
        print(f"apg lr={lr:g}: {summary['apg'][f'{lr:g}']}", flush=True)
    files.save_npz(out / "results.npz", results)
    files.save_json(out / "summary.json", summary)
    plot(out)
    print(f"pd: {summary['pd_cost']:.3e}\npgsd: {summary['pgsd']}")
    print(f"wrote {out}/results.npz, summary.json, apg_vs_pgsd.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())

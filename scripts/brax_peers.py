"""PGSD, the exact gradient and REINFORCE against brax's ARS and PPO (linear and MLP) on a task.

    python scripts/brax_peers.py [CONFIG] [--seeds 3] [--eval-keys 20] [--every-log 12]
        [--long-steps N]
        [--ppo-steps N] [--mlp-steps N] [--ars-steps N] [--tune-seeds 1] [--tune-frac 1.0]
        [--ppo-lr 3e-4:0,2,4,6] [--mlp-lr 3e-4:0,2,4,6] [--ars-step 0.015:1,3,5]
        [--ars-noise 0.025,0.1] [--only pgsd,exact,reinforce,ars,ppo_linear,ppo_mlp,...]
        [--set KEY=VALUE ...] [--out DIR] [--plot-only]

A run with --only a subset updates those methods of the earlier run in DIR (and reuses its
tuning cells of the same budget); pgsd must be there (it sets the target).

The project's learners run as in CONFIG (configs/arm.toml: H = 5, tuned step sizes, 2000 steps);
ARS and PPO through :mod:`pgsd_jax.interop.brax_trainers` (brax's own trainers, unchanged), the
linear variants from the same PD theta0. Every method is scored the same way: the mean one-step
cost of one evaluation pass of ``period`` steps from the start over the same ``--eval-keys``
fixed keys (``evaluation.evaluate``; for brax, its Evaluator on the identical evaluation env).

Environment steps: executed steps for PGSD and exact; (1 + K) x executed for REINFORCE (its K
extra H-step episodes from each window's start, simulated); brax's own count for ARS and PPO.
Wall time, compile excluded (each method's compile time is reported beside it): for the
project's learners a steady jitted call of one seed (the median over seeds after the first),
spread over the run by steps; for brax, its ``training/walltime`` (evaluations excluded) less
the compile in the first epoch (:func:`steady_wall`). One process, seeds one after another.

Tuning (the rule of ``pgsd tune``, scaled down): each grid cell runs on ``--tune-seeds`` tuning
seeds (1000 + i) for ``--tune-frac`` of the final budget; the score is the mean evaluation
cost over the run's evaluation points (area under the curve); a cell diverged if any
evaluation is not finite or above 10x the start; the choice is ``tune.pick`` (rule "octaves",
margin 1) over the step-size exponents, lowest score over the other options. Before it, as in
``pgsd tune`` but with fewer points: a best step size below the first divergence at the grid's
end extends the grid there (at most twice), and a gap of more than an octave between the largest
stable step and the first diverged one gets one step size in its middle, and the largest step
size the rule allows (half the edge) is tried if it was not. A grid is
``alpha0:j1,j2,...`` for alpha0 * 2^j. The tuning's environment steps and wall time are
reported. Writes DIR/results.npz, DIR/summary.json, DIR/brax_peers.png.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import jax
import numpy as np

from pgsd_jax import files, stats
from pgsd_jax.experiments import config, experiment, runtime
from pgsd_jax.experiments.procedures import tune
from pgsd_jax.interop import brax_trainers
from pgsd_jax.learning import evaluation
from pgsd_jax.learning.learn import make_learner

PROJECT = ("pgsd", "exact", "reinforce", "pgsd_long")
BRAX = ("ars", "ppo_linear", "ppo_mlp", "ppo_mlp_normal")
LABELS = {
    "pgsd": "PGSD",
    "pgsd_long": "PGSD, longer run",
    "exact": "exact gradient",
    "reinforce": "REINFORCE",
    "ars": "ARS (brax, linear)",
    "ppo_linear": "PPO (brax, linear)",
    "ppo_mlp": "PPO (brax, default MLP)",
    "ppo_mlp_normal": "PPO (brax MLP, unsquashed)",
}
# PPO settings held fixed (not tuned): small batches for a CPU, brax's other defaults.
PPO, PPO_LINEAR = brax_trainers.PPO_CPU, brax_trainers.PPO_LINEAR  # held fixed (not tuned)
ARS = brax_trainers.ARS_DIRECTIONS


def n_diverged(cost) -> int:
    """Seeds (rows of cost (S, E)) with an evaluation not finite or above 10x their start."""
    cost = np.asarray(cost)
    return int(np.sum(~np.all(np.isfinite(cost) & (cost < 10 * cost[:, :1]), axis=1)))


def grid(text: str):
    """'alpha0:j1,j2' -> [(j, alpha0 * 2^j)]; 'a,b' -> [(None, a), (None, b)]."""
    if ":" in text:
        base, js = text.split(":")
        return [(float(j), float(base) * 2.0 ** float(j)) for j in js.split(",")]
    return [(None, float(v)) for v in text.split(",")]


def ci(x) -> list[float]:
    m, lo, hi = stats.mean_ci(np.asarray(x, np.float64))
    return [float(m), float(lo), float(hi)]


def project_method(cfg, problem, name, score, n_checkpoints, total):
    """One of the project's learners for ``total`` executed steps, seed by seed: cost (S, E) at
    steps (E,), wall (E,)."""
    method = cfg.method[name.removesuffix("_long")]
    estimator, optimizer = method.make()
    n_updates = total // problem.H
    run_one = jax.jit(make_learner(estimator, optimizer, n_updates).run)
    keys = experiment.seed_keys(cfg)
    ups = np.unique(np.geomspace(1, n_updates, n_checkpoints).round().astype(int)) - 1
    costs, times, diverged = [], [], 0
    for key in keys:
        start = time.perf_counter()
        res = jax.block_until_ready(run_one(key, problem))
        times.append(time.perf_counter() - start)
        hist = np.asarray(res.theta_hist)[ups]
        costs.append(np.concatenate([[score(problem.theta0[None])[0]], score(hist)]))
        diverged += int(res.diverged)
    steady = float(np.median(times[1:])) if len(times) > 1 else times[0]
    compile_s = max(times[0] - steady, 0.0)
    steps = np.concatenate([[0], (ups + 1) * problem.H])
    factor = 1 + method.options.get("K", 0) if name == "reinforce" else 1
    wall = steps / total * steady  # compile excluded (it is compile_s, reported)
    info = {
        "first_call_s": round(times[0], 2),
        "steady_s": round(steady, 3),
        "compile_s": round(compile_s, 2),
        "diverged": diverged,
        "steps_per_s_steady": round(total * factor / steady),
        "alpha": method.alpha,
    }
    return steps * factor, np.stack(costs), wall, info


def steady_wall(steps, train_s):
    """brax's training wall time (E,) less the compile in its first epoch, estimated as the
    first chunk's time minus its steps at the median rate of the later chunks: (wall (E,),
    compile_s)."""
    d_t, d_s = np.diff(train_s), np.diff(steps)
    rate = float(np.median(d_t[1:] / d_s[1:])) if len(d_t) > 1 else 0.0
    compile_s = max(float(d_t[0] - rate * d_s[0]), 0.0)
    return np.where(steps > 0, train_s - compile_s, 0.0), compile_s


def brax_run(name, problem, seed, steps, eval_keys, episode, num_evals, **hyper):
    if name == "ars":
        kw = dict(ARS, **hyper)
        return brax_trainers.run_ars(
            problem,
            seed,
            steps,
            eval_keys=eval_keys,
            episode_length=episode,
            num_evals=num_evals,
            **kw,
        )
    policy = name.split("_", 1)[1]
    kw = dict(PPO, **(PPO_LINEAR if policy == "linear" else {}), **hyper)
    return brax_trainers.run_ppo(
        problem,
        seed,
        steps,
        eval_keys=eval_keys,
        policy=policy,
        episode_length=episode,
        num_evals=num_evals,
        **kw,
    )


def tune_brax(
    name, problem, steps, eval_keys, episode, num_evals, grids, seeds, log, extend=2, reuse=()
):
    """The grid of one brax method (module docstring): (choice dict, rows, cost dict).

    Bracketing as ``pgsd tune``: when the best stable step size is the smallest tried (or every
    one diverged), or the largest with no divergence, one more grid step is tried on that side,
    at most ``extend`` times per option setting. ``reuse``: rows of an earlier tuning with the
    same steps and seeds; their cells are not run again (their cost is the earlier pass's)."""
    alphas, others = grids
    exps = sorted(j for j, _ in alphas)
    alpha0 = dict(alphas)[exps[0]] / 2.0 ** exps[0]
    spacing = min(np.diff(exps)) if len(exps) > 1 else 1.0
    rows, tried = [], {}
    start, sim = time.perf_counter(), 0

    def cell(j, other):
        nonlocal sim
        alpha = alpha0 * 2.0**j
        for row in reuse:
            if np.isclose(row["alpha"], alpha, rtol=1e-9) and row["other"] == other:
                rows.append(row)
                log(f"  tune {name} alpha={alpha:.4g} other={other} (earlier pass) {row}")
                return alpha, row["score"], row["diverged"]
        hyper = (
            {"step_size": alpha, "exploration_noise_std": other}
            if name == "ars"
            else {"learning_rate": alpha}
        )
        runs = [
            brax_run(name, problem, 1000 + i, steps, eval_keys, episode, num_evals, **hyper)
            for i in range(seeds)
        ]
        c = np.stack([r.cost for r in runs])
        bad = n_diverged(c)
        score = float(np.inf if bad else c.mean())
        sim += sum(int(r.steps[-1]) for r in runs)
        rows.append({"alpha": alpha, "other": other, "score": score, "diverged": bad})
        log(f"  tune {name} alpha={alpha:.4g} other={other} score={score:.4e} bad={bad}")
        return alpha, score, bad

    for other in others:
        table = {j: cell(j, other) for j in exps}
        for _ in range(extend):  # bracket: the best below the first divergence is inside
            best = tune.pick(table, "none")
            lo, hi = min(table), max(table)
            if best is None or best == lo:
                j = lo - spacing
            elif best == hi and not any(table[k][2] for k in table):
                j = hi + spacing
            else:
                break
            table[j] = cell(j, other)
        bad = [j for j in sorted(table) if table[j][2]]
        ok = [j for j in sorted(table) if bad and j < bad[0]]
        if ok and bad[0] - ok[-1] > 1.0 + 1e-9:  # edge: one point between, an octave or more
            j = (ok[-1] + bad[0]) / 2
            table[j] = cell(j, other)
        limit = tune.cap(table, "octaves", 1.0)
        if np.isfinite(limit) and limit > min(table) and limit not in table:
            table[limit] = cell(limit, other)  # refine: the largest step size the rule allows
        best = tune.pick(table, "octaves", 1.0)
        if best is not None:
            tried[other] = (table[best][0], table[best][1])
    if not tried:
        raise RuntimeError(f"{name}: every tuning cell diverged")
    other = min(tried, key=lambda o: tried[o][1])
    choice = {"alpha": tried[other][0], "other": other, "score": tried[other][1]}
    cost = {
        "cells": len(rows),
        "seeds": seeds,
        "env_steps": sim,
        "wall_s": round(time.perf_counter() - start, 1),
    }
    return choice, rows, cost


def steps_to_target(steps, cost, target):
    """First evaluation step where the seed-mean cost is at or below target, else None."""
    m = np.nanmean(cost, axis=0)
    hit = np.flatnonzero(m <= target)
    return (int(steps[hit[0]]), int(hit[0])) if hit.size else (None, None)


def plot(out: Path) -> Path:
    """Cost against environment steps and against wall time (log x), from results.npz."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    r = files.load_npz(out / "results.npz")
    summary = json.loads((out / "summary.json").read_text())
    task, target_steps = summary.get("task", "arm"), summary.get("target_steps", 2000)
    names = [n for n in (*PROJECT, *BRAX) if f"{n}_cost" in r]
    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 4.6), sharey=True)
    for n in names:
        steps, cost, wall = r[f"{n}_steps"], r[f"{n}_cost"], r[f"{n}_wall"]
        keep = steps > 0
        m, lo, hi = stats.mean_ci(cost)
        for ax, x in ((a, steps), (b, wall)):
            (line,) = ax.plot(
                x[keep], m[keep], ".-", ms=4, label=f"{LABELS[n]} ({cost.shape[0]} seeds)"
            )
            ax.fill_between(x[keep], lo[keep], hi[keep], color=line.get_color(), alpha=0.2, lw=0)
    for ax, xl in (
        (a, "environment steps (simulated, per learner)"),
        (b, "wall time (s) per learner, compile excluded"),
    ):
        ax.axhline(float(r["pd_cost"]), color="gray", ls="--", lw=1, label="initial PD")
        ax.axhline(
            float(r["target"]), color="k", ls=":", lw=1, label=f"PGSD after {target_steps} steps"
        )
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel(xl)
        ax.grid(True, which="both", alpha=0.3)
    a.set_ylabel("mean one-step cost of an evaluation pass")
    a.legend(fontsize=7)
    fig.suptitle(f"{task}: PGSD and peers, same evaluation (95% CI over seeds)")
    fig.tight_layout()
    fig.savefig(out / "brax_peers.png", dpi=120)
    plt.close(fig)
    return out / "brax_peers.png"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("config", nargs="?", default=str(config.default_config_path()))
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--eval-keys", type=int, default=20)
    p.add_argument("--every-log", type=int, default=12, help="log-spaced checkpoints (learners)")
    p.add_argument("--num-evals", type=int, default=11, help="evaluations per brax run")
    p.add_argument(
        "--long-steps",
        type=int,
        default=0,
        help="executed steps of exact and REINFORCE "
        "(default: the config's, as PGSD's; PGSD's cost there is the target either way)",
    )
    p.add_argument("--ppo-steps", type=int, default=500_000)
    p.add_argument("--mlp-steps", type=int, default=300_000)
    p.add_argument("--ars-steps", type=int, default=1_000_000)
    p.add_argument("--tune-seeds", type=int, default=1)
    p.add_argument("--tune-frac", type=float, default=1.0)
    p.add_argument("--ppo-lr", default="3e-4:0,2,4,6")
    p.add_argument("--mlp-lr", default="3e-4:0,2,4,6", help="both PPO MLP variants")
    p.add_argument("--ars-step", default="0.015:1,3,5")
    p.add_argument("--ars-noise", default="0.025,0.1")
    p.add_argument("--only", default=",".join((*PROJECT, *BRAX)))
    p.add_argument("--out", default="runs/brax_peers")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override")
    p.add_argument("--plot-only", action="store_true")
    args = p.parse_args(argv)
    out = Path(args.out)
    if args.plot_only:
        print(f"wrote {plot(out)}")
        return 0
    # Each brax call builds new closures: the persistent cache (the pgsd command's,
    # PGSD_CACHE_DIR) lets later runs reuse compiles.
    runtime.use_cache(min_compile_s=1.0)
    cfg = config.load(args.config, (f"seeds={args.seeds}", *args.set))
    problem = experiment.build_problem(cfg)
    episode = experiment.eval_steps(cfg)
    eval_keys = jax.random.split(jax.random.PRNGKey(cfg.seed + 1), args.eval_keys)
    evaluate = jax.jit(lambda th, k: evaluation.evaluate(problem, th, k, episode)[0])
    n_k = len(eval_keys)

    def score(thetas):  # (N, k, m) -> (N,): mean one-step cost over the evaluation keys
        thetas = np.asarray(thetas)
        th = np.repeat(thetas, n_k, axis=0)
        keys = np.tile(np.asarray(eval_keys), (len(thetas), 1))
        return np.asarray(evaluate(th, keys)).reshape(len(thetas), n_k).mean(1)

    def log(line):
        print(line, flush=True)

    only = args.only.split(",")
    missing = [n for n in only if n in PROJECT and n.removesuffix("_long") not in cfg.method]
    if missing:
        raise SystemExit(
            f"--only: {missing} have no [method.NAME] table in {args.config}; leave them out"
        )
    t_script = time.perf_counter()
    results, summary = (
        {},
        {
            "config": args.config,
            "seeds": args.seeds,
            "eval_keys": n_k,
            "episode": episode,
            "methods": {},
            "tuning": {},
            "loadavg_start": [round(x, 2) for x in os.getloadavg()],
        },
    )
    if len(only) < len(PROJECT) + len(BRAX) and (out / "summary.json").exists():
        # a partial run updates the selected methods of an earlier run in DIR
        results = {**files.load_npz(out / "results.npz"), **results}
        earlier = json.loads((out / "summary.json").read_text())
        for m in earlier.get("methods", {}).values():
            m.setdefault("seeds", earlier.get("seeds"))
        for part in ("methods", "tuning"):
            summary[part] = {**earlier.get(part, {}), **summary[part]}
    results["pd_cost"] = score(problem.theta0[None])[0]
    summary["pd_cost"] = float(results["pd_cost"])

    def save():
        files.save_npz(out / "results.npz", results)
        files.save_json(out / "summary.json", summary)

    for name in (n for n in PROJECT if n in only):
        total = cfg.steps if name == "pgsd" else (args.long_steps or cfg.steps)
        if name == "pgsd_long" and not args.long_steps:
            continue  # PGSD beyond the target's budget, only when asked for
        steps, cost, wall, info = project_method(cfg, problem, name, score, args.every_log, total)
        results.update({f"{name}_steps": steps, f"{name}_cost": cost, f"{name}_wall": wall})
        summary["methods"][name] = {
            **info,
            "seeds": args.seeds,
            "steps": int(steps[-1]),
            "final_cost_mean_ci": ci(cost[:, -1]),
        }
        log(f"{name}: {summary['methods'][name]}")
        save()
    if "pgsd_cost" not in results:
        raise SystemExit("no PGSD curve: run with pgsd in --only first (it sets the target)")
    target = float(np.mean(results["pgsd_cost"][:, -1]))
    results["target"], summary["target"] = target, target
    summary["task"], summary["target_steps"] = cfg.task, int(results["pgsd_steps"][-1])

    budgets = {
        "ars": args.ars_steps,
        "ppo_linear": args.ppo_steps,
        "ppo_mlp": args.mlp_steps,
        "ppo_mlp_normal": args.mlp_steps,
    }
    for name in (n for n in BRAX if n in only):
        if name == "ars":
            grids = (grid(args.ars_step), [v for _, v in grid(args.ars_noise)])
        else:
            grids = (grid(args.ppo_lr if name == "ppo_linear" else args.mlp_lr), [None])
        tune_steps = int(budgets[name] * args.tune_frac)
        prev = summary["tuning"].get(name, {})
        same = prev.get("steps_per_run") == tune_steps
        if not (same and prev["cost"]["seeds"] == args.tune_seeds):
            prev = {}
        choice, rows, tcost = tune_brax(
            name,
            problem,
            tune_steps,
            eval_keys,
            episode,
            args.num_evals,
            grids,
            args.tune_seeds,
            log,
            reuse=prev.get("rows", ()),
        )
        rows += [r for r in prev.get("rows", ()) if r not in rows]  # earlier cells not revisited
        tcost["cells"] = len(rows)
        tcost["env_steps"] = len(rows) * tune_steps * args.tune_seeds
        if prev:  # the earlier pass's time is part of the tuning's cost
            tcost["wall_s"] = round(tcost["wall_s"] + prev["cost"]["wall_s"], 1)
            tcost["passes"] = prev["cost"].get("passes", 1) + 1
        summary["tuning"][name] = {
            "choice": choice,
            "rows": rows,
            "cost": tcost,
            "steps_per_run": tune_steps,
        }
        log(f"tuned {name}: {choice} cost {tcost}")
        hyper = (
            {"step_size": choice["alpha"], "exploration_noise_std": choice["other"]}
            if name == "ars"
            else {"learning_rate": choice["alpha"]}
        )
        runs = [
            brax_run(
                name, problem, seed, budgets[name], eval_keys, episode, args.num_evals, **hyper
            )
            for seed in range(args.seeds)
        ]
        steps = runs[0].steps
        cost = np.stack([r.cost for r in runs])
        train = np.stack([r.train_s for r in runs])
        walls, compiles = zip(*(steady_wall(steps, t) for t in train), strict=True)
        results.update(
            {f"{name}_steps": steps, f"{name}_cost": cost, f"{name}_wall": np.mean(walls, axis=0)}
        )
        last = [m for m in runs[0].metrics if "training/sps" in m]
        summary["methods"][name] = {
            **hyper,
            "seeds": args.seeds,
            "steps": int(steps[-1]),
            "final_cost_mean_ci": ci(cost[:, -1]),
            "diverged": n_diverged(cost),
            "train_wall_s": [round(float(t), 1) for t in train[:, -1]],
            "compile_s": [round(c, 1) for c in compiles],
            "total_wall_s": [round(r.total_s, 1) for r in runs],
            "steps_per_s_steady": round(float(steps[-1] / np.mean([w[-1] for w in walls]))),
            "brax_training_sps_last": round(float(last[-1]["training/sps"])) if last else None,
        }
        log(f"{name}: {summary['methods'][name]}")
        save()

    table = {}
    for name in (n for n in (*PROJECT, *BRAX) if f"{n}_cost" in results):
        steps, cost, wall = (results[f"{name}_{x}"] for x in ("steps", "cost", "wall"))
        reached, i = steps_to_target(steps, cost, target)
        m = np.nanmean(cost, axis=0)
        table[name] = {
            "env_steps": reached,
            "wall_s": None if i is None else round(float(wall[i]), 2),
            "budget": int(steps[-1]),
            "best_mean": float(np.nanmin(m)),
            "best_at": int(steps[int(np.nanargmin(m))]),
        }
    summary["to_target"] = table
    summary["script_wall_s"] = round(time.perf_counter() - t_script, 1)
    summary["loadavg_end"] = [round(x, 2) for x in os.getloadavg()]
    save()
    plot(out)
    log(f"pd: {summary['pd_cost']:.4e}  target (PGSD at {cfg.steps} steps): {target:.4e}")
    for name, row in table.items():
        log(f"{name}: {row}")
    log(f"wrote {out}/results.npz, summary.json, brax_peers.png in {summary['script_wall_s']} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())

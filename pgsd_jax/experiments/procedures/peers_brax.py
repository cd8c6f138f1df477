"""brax's trainers as methods of ``pgsd peers`` (:mod:`pgsd_jax.experiments.procedures.peers`):
their settings, one run, the tuning cells :func:`tune.search` runs, and the final seeds.

A trainer's step size (ARS ``step_size``, PPO and APG ``learning_rate``) is alpha; its grid is
alpha0 * 2^j. A cell (step size, options) runs the trainer once per tuning seed; its curve is
the run's evaluation costs c (num_evals,), c[0] at the start. Without learning (alpha = 0) the
curve would stay at c[0], the same at every step size (a seed's start depends on the seed only:
theta0, or PPO's network init from the seed), so alpha = 0 costs no run. A run diverged when

    any c not finite, or any c[1:] > max(diverge_cost, c[0])

and :func:`tune.scores` also counts it unstable when mean(c) > c[0] (worse than not learning).
"""

from __future__ import annotations

import inspect
from typing import NamedTuple

import numpy as np

from pgsd_jax.experiments.procedures import tune
from pgsd_jax.interop import brax as pgsd_brax


class BraxMethod(NamedTuple):
    """A brax trainer as a peer: ``trainer`` ("ars", "ppo", "apg"), the name of its step-size
    argument ``alpha``, the centre of its step-size grid ``alpha0``, the settings held fixed
    (``fixed``: not tuned), the default option grid (``grid``) and budget (env steps)."""

    trainer: str
    alpha: str
    alpha0: float
    fixed: dict
    grid: dict
    budget: int


PPO_CPU = dict(num_envs=64, batch_size=64, unroll_length=10, num_minibatches=8)
"""PPO's batches for a CPU (brax's other defaults): the settings docs/peers.md held fixed."""
BRAX = {
    "ars": BraxMethod(
        "ars", "step_size", 0.12, dict(number_of_directions=8, top_directions=4),
        {"exploration_noise_std": [0.025, 0.1]}, 1_000_000,
    ),
    "ppo_linear": BraxMethod(
        "ppo", "learning_rate", 1.2e-3,
        dict(PPO_CPU, policy="linear", init_std=0.1, value_hidden=(64, 64)), {}, 500_000,
    ),
    "ppo_mlp": BraxMethod("ppo", "learning_rate", 1.2e-3, dict(PPO_CPU, policy="mlp"), {}, 300_000),
    "ppo_mlp_normal": BraxMethod(
        "ppo", "learning_rate", 1.2e-3, dict(PPO_CPU, policy="mlp_normal"), {}, 300_000,
    ),
    "apg": BraxMethod("apg", "learning_rate", 0.1, dict(horizon=32, num_envs=1), {}, 10_240),
}  # fmt: skip
"""The brax methods by name. The defaults reproduce docs/peers.md's grids with factors -2, 0, 2
(ARS 0.03, 0.12, 0.48; PPO 3e-4, 1.2e-3, 4.8e-3) and its budgets."""
TRAINERS = {"ars": pgsd_brax.run_ars, "ppo": pgsd_brax.run_ppo, "apg": pgsd_brax.run_apg}


SET_HERE = ("problem", "seed", "num_timesteps", "eval_keys", "episode_length", "num_evals",
            "progress_fn", "environment", "eval_env", "num_eval_envs", "wrap_env_fn",
            "network_factory", "policy_updates")  # fmt: skip
"""Trainer arguments ``pgsd peers`` sets itself (not options)."""


def check_options(name: str, options) -> None:
    """ValueError naming the field unless every name in ``options`` (a grid's or a fixed
    setting's) is an argument of method ``name``'s trainer: of its ``pgsd_jax.interop.brax``
    wrapper or of brax's ``train`` it passes them on to (not the step size, which is tuned,
    nor what :data:`SET_HERE` lists)."""
    spec = BRAX[name]
    wrapper = TRAINERS[spec.trainer]
    brax_train = getattr(pgsd_brax.brax_training(), spec.trainer).train
    known = set(inspect.signature(wrapper).parameters) | set(
        inspect.signature(brax_train).parameters
    )
    known -= {*SET_HERE, spec.alpha, "kwargs", "apg_kwargs", "ars_kwargs", "ppo_kwargs"}
    unknown = sorted(set(options) - known)
    if unknown:
        raise ValueError(
            f"{name}: unknown setting(s) {unknown} (the step size {spec.alpha!r} is tuned); "
            f"expected some of {sorted(known)}"
        )


def steady_wall(steps, train_s):
    """brax's training wall time train_s (E,) at steps (E,) less the compile in its first
    epoch, estimated as that epoch's time minus its steps at the median rate of the later
    epochs: (wall (E,), compile_s)."""
    d_t, d_s = np.diff(train_s), np.diff(steps)
    rate = float(np.median(d_t[1:] / d_s[1:])) if len(d_t) > 1 else 0.0
    compile_s = max(float(d_t[0] - rate * d_s[0]), 0.0)
    return np.where(steps > 0, train_s - compile_s, 0.0), compile_s


def diverged(cost, diverge_cost: float) -> bool:
    """Whether a run's evaluation curve cost (E,) diverged (module docstring)."""
    cost = np.asarray(cost, np.float64)
    return bool(not np.all(np.isfinite(cost)) or np.any(cost[1:] > max(diverge_cost, cost[0])))


def _settings(name: str, s, hyper: dict) -> dict:
    """Method ``name``'s trainer settings: its fixed ones, ``s.options[name]`` over them and
    ``hyper`` (step size and options) over both."""
    return {**BRAX[name].fixed, **s.options.get(name, {}), **hyper}


def evaluations(name: str, steps: int, episode: int, s, hyper: dict) -> int:
    """The evaluations a run of ``name`` makes: ``s.num_evals``, or for ARS fewer where its
    epochs are longer than their spacing (``pgsd_jax.interop.brax.ars_evaluations``)."""
    if BRAX[name].trainer != "ars":
        return s.num_evals
    return pgsd_brax.ars_evaluations(steps, episode, s.num_evals, _settings(name, s, hyper))


def run(name: str, problem, seed: int, steps: int, eval_keys, episode: int, s, hyper: dict):
    """One run of method ``name`` at :func:`_settings` for ``steps`` env steps with
    :func:`evaluations` evaluations on eval_keys (E, 2) (``s``: the ``peers.Settings``): a
    TrainerRun."""
    spec = BRAX[name]
    kwargs = _settings(name, s, hyper)
    return TRAINERS[spec.trainer](
        problem, seed, steps, eval_keys=eval_keys, episode_length=episode,
        num_evals=s.num_evals, **kwargs,
    )  # fmt: skip


def grid(name, problem, steps: int, eval_keys, episode: int, s, count: dict):
    """``make_run`` for :func:`tune.search`: options -> run(alphas (A,), seeds (S,)) ->
    (cost (A, S, :func:`evaluations`), diverged (A, S)), one trainer run per nonzero step
    size and seed, alpha = 0 each seed's start held (module docstring); a cell asked for
    again is not run again. Adds each run's environment steps to count["env_steps"] and one
    to count["runs"]."""
    alpha_name = BRAX[name].alpha
    limit = float(problem.diverge_cost)

    def make_run(options):
        done: dict = {}  # (alpha, seed) -> cost (num_evals,): search may ask for a cell again

        def cells(alphas, seeds):
            alphas = np.asarray(alphas, np.float64)
            n_evals = evaluations(name, steps, episode, s, options)  # the step size: not in it
            cost = np.full((len(alphas), len(seeds), n_evals), np.nan)
            bad = np.zeros((len(alphas), len(seeds)), bool)
            live = np.flatnonzero(alphas != 0)
            for i in live:
                hyper = {**options, alpha_name: float(alphas[i])}
                for j, seed in enumerate(seeds):
                    if (float(alphas[i]), int(seed)) not in done:
                        r = run(name, problem, int(seed), steps, eval_keys, episode, s, hyper)
                        count["env_steps"] += int(r.steps[-1])
                        count["runs"] += 1
                        done[float(alphas[i]), int(seed)] = r.cost
                    cost[i, j] = done[float(alphas[i]), int(seed)]
                    bad[i, j] = diverged(cost[i, j], limit)
            cost[alphas == 0] = cost[live[0], :, :1]
            return cost, bad

        return cells

    return make_run


def tune_method(name, cfg, problem, s, budget: int, eval_keys, episode: int, progress_fn):
    """(hyperparameters at the choice, {"alpha0", "steps_per_run", "env_steps", "runs",
    "wall_s"}, the search's result), or (hyperparameters, None, None) when ``name`` is in
    s.fixed (alpha0 and each option's first value):
    :func:`tune.search` over alpha0 * 2^s.factors and the option grid, each cell a run of
    s.tune_frac x ``budget`` env steps on each tuning seed (root cfg.seed + 1000, then + i)."""
    spec = BRAX[name]
    alpha0 = float(s.alpha0.get(name, spec.alpha0))
    options = s.grids.get(name, spec.grid)
    if name in s.fixed:
        return {spec.alpha: alpha0, **{k: v[0] for k, v in options.items()}}, None, None
    steps = max(1, int(budget * s.tune_frac))
    root = cfg.seed + tune.TUNE_SEED_OFFSET
    seeds = [root + i for i in range(s.tune_seeds)]
    vseeds = [root + tune.TUNE_SEED_OFFSET + i for i in range(s.validate)] or None
    count = {"env_steps": 0, "runs": 0}
    factors = tune.check_arguments(s.tune_seeds, s.factors, s.rule, s.margin, s.validate)
    res = tune.search(
        grid(name, problem, steps, eval_keys, episode, s, count), alpha0, options, seeds,
        factors, None, s.extend, s.rule, s.margin, s.worse_tol, vseeds, progress_fn, name,
    )  # fmt: skip
    info = {"alpha0": alpha0, "steps_per_run": steps, **count, "wall_s": res["wall_s"]}
    return {spec.alpha: res["alpha"], **res["options"]}, info, res


def curve(name, problem, seeds: int, budget: int, eval_keys, episode: int, s, hyper) -> dict:
    """Method ``name`` at ``hyper`` on seeds 0..seeds-1: {"steps" (E,), "cost" (S, E) as
    measured, "wall" (E,) (the seeds' mean :func:`steady_wall`), "theta" (S, k, m) or None
    (PPO's MLPs), "diverged" (seeds), "evaluations" (E: :func:`evaluations`), and per seed
    "compile_s", "total_s" (the whole call)}."""
    runs = [run(name, problem, i, budget, eval_keys, episode, s, hyper) for i in range(seeds)]
    steps = runs[0].steps
    walls, compiles = zip(*(steady_wall(steps, r.train_s) for r in runs), strict=True)
    cost = np.stack([r.cost for r in runs])
    limit = float(problem.diverge_cost)
    theta = None if runs[0].theta is None else np.stack([r.theta for r in runs])
    return {
        "steps": steps,
        "cost": cost,
        "wall": np.mean(walls, axis=0),
        "theta": theta,
        "diverged": sum(diverged(c, limit) for c in cost),
        "evaluations": len(steps),
        "compile_s": list(compiles),
        "total_s": [r.total_s for r in runs],
    }

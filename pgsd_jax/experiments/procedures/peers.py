"""``pgsd peers``: the project's learners and brax's trainers at stated environment-step
budgets, every method tuned by one procedure and scored by one evaluation.

    methods  learners: estimators with a [method.NAME] table in the config (pgsd, exact,
             reinforce, ...); brax: the trainers of :data:`BRAX` (ars, ppo_linear, ppo_mlp,
             ppo_mlp_normal, apg), through :mod:`pgsd_jax.interop.brax`, the linear ones from
             the task's theta0
    budget   environment steps per run: a learner's simulated steps (executed steps x
             steps_per_update / H, so REINFORCE's K extra episodes count), brax's own count
    score    every method's curve is the mean one-step cost of one evaluation pass of
             ``experiment.eval_steps(cfg)`` steps from the start, over the same E fixed keys
             split(PRNGKey(cfg.seed + 1), E): ``learning.evaluation.evaluate`` for a learner's
             theta at log-spaced checkpoints, brax's Evaluator on the same start and noise
             (equal for linear policies: tests/test_brax_peers.py) at its num_evals points
    tuning   :func:`pgsd_jax.experiments.procedures.tune.search` for every method (bracket, edge,
             refine, the choice rule, validation): a learner through ``tune.tune`` (``pgsd
             tune``'s cells: the compiled learner, scored by its mean training cost), a brax
             trainer with one trainer run per cell and seed, scored by its mean evaluation cost
             over the run (both an area under the learning curve; a brax run reports no
             training cost), its instability as :mod:`peers_brax` says. Tuning seeds: root
             cfg.seed + 1000 (brax: seeds root + i), runs of ``tune_frac`` x the budget;
             validation seeds: root + 1000 past that
    final    S runs at the choice (S = cfg.seeds, or the method's own count), one after
             another: learner seed i from ``experiment.seed_keys(cfg)[i]`` (as ``pgsd run
             --seeds S``), brax seed i
    to target  if pgsd ran: the first evaluation step where a method's seed-mean cost is at or
             below PGSD's final mean
    benchmark  a task with its benchmark's own score (Gymnasium's tasks, Playground's: their
             module's ``benchmark_scores``, what ``pgsd run`` writes) also scores every final
             linear policy (a learner's, ARS's, PPO's and APG's linear ones; not PPO's MLPs)
             and the start there, ``env.score_episodes`` episodes per seed

An episodic task (``Task.episode``) is evaluated over one episode (E passes of L steps, the
steps after a termination at its dead cost: ``learning.evaluation``), and brax's trainers run
episodes of L steps whose terminating reward carries the same dead cost
(:mod:`pgsd_jax.interop.brax.env`), so both read the same cost. brax restarts each of its envs
at the start it first drew for it; the learner draws a new start per episode.

Wall time per method, compile excluded: a learner's steady jitted call of one seed (the
median over seeds after the first), spread over the run by steps; brax's ``training/walltime``
less the compile of its first epoch (:func:`peers_brax.steady_wall`).
"""

from __future__ import annotations

import dataclasses
import time

import jax
import numpy as np

from pgsd_jax import envs, estimators, files, stats
from pgsd_jax.experiments import experiment
from pgsd_jax.experiments.config import is_controller
from pgsd_jax.experiments.procedures import peers_brax, tune
from pgsd_jax.experiments.procedures.peers_brax import BRAX
from pgsd_jax.experiments.results import theta_arrays
from pgsd_jax.learning import evaluation
from pgsd_jax.learning.learn import make_learner


@dataclasses.dataclass(frozen=True)
class Settings:
    """What ``pgsd peers`` runs, beside the experiment config (the CLI's flags)."""

    methods: tuple[str, ...]
    """Learners (estimators with a [method.NAME] table) and brax trainers (:data:`BRAX`)."""
    budgets: dict = dataclasses.field(default_factory=dict)
    """Method -> environment steps per run; default: a learner's cfg.steps executed steps,
    a brax trainer's :data:`BRAX` budget."""
    seeds: dict = dataclasses.field(default_factory=dict)
    """Method -> its number of final seeds S (default cfg.seeds): brax runs cost far more."""
    eval_keys: int = 20
    """E, the fixed evaluation keys every method is scored on."""
    num_evals: int = 11
    """Evaluations per brax run (the start and num_evals - 1 after training epochs)."""
    checkpoints: int = 12
    """Log-spaced checkpoints of a learner's run at which its theta is evaluated."""
    fixed: tuple[str, ...] = ()
    """Methods run at their given hyperparameters, not tuned (a learner: the config's; brax:
    alpha0 and the first value of each grid option)."""
    tune_seeds: int = 1
    """Tuning seeds per cell (``pgsd tune``'s --seeds)."""
    tune_frac: float = 1.0
    """A tuning run's budget as a fraction of the final runs' budget."""
    factors: tuple[float, ...] = (-2.0, 0.0, 2.0)
    """Exponents j of the step sizes alpha0 * 2^j of every method's grid."""
    extend: int = 2
    """Extensions of a grid whose best step size is at its end (``pgsd tune --extend``)."""
    rule: str = "region"
    """The choice rule (:func:`pgsd_jax.experiments.procedures.step_choice.pick`)."""
    margin: float = 1.0
    """The rule's margin in octaves."""
    worse_tol: float = 0.0
    """How much worse than its start (alpha 0) a seed may end before it counts as unstable."""
    validate: int = 0
    """Validation seeds of the choice (0: none; ``pgsd tune`` validates on 20)."""
    alpha0: dict = dataclasses.field(default_factory=dict)
    """Method -> the centre of its step-size grid (default: a learner's config alpha, a brax
    trainer's :data:`BRAX` alpha0)."""
    grids: dict = dataclasses.field(default_factory=dict)
    """Method -> {option: values} tried beside the step sizes (default: :data:`BRAX`'s)."""
    options: dict = dataclasses.field(default_factory=dict)
    """brax method -> {setting: value} over its fixed settings (e.g. apg horizon)."""

    def to_dict(self) -> dict:
        """Plain data (for peers.json and the provenance hash)."""
        return dataclasses.asdict(self)


LABELS = {
    "pgsd": "PGSD",
    "exact": "exact gradient",
    "reinforce": "REINFORCE",
    "ars": "ARS (brax, linear)",
    "ppo_linear": "PPO (brax, linear)",
    "ppo_mlp": "PPO (brax, default MLP)",
    "ppo_mlp_normal": "PPO (brax MLP, unsquashed)",
    "apg": "APG (brax, linear)",
}
"""Figure labels of the usual methods (others are labelled by name)."""


def is_learner(cfg, name: str) -> bool:
    """Whether ``name`` is one of the project's learners in ``cfg``: an estimator (not a
    controller) with a [method.NAME] table."""
    return name in cfg.method and name in estimators.names() and not is_controller(name)


def _positive_int(field: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise ValueError(f"{field}: expected a positive integer, got {value!r}")
    return int(value)


def check(cfg, s: Settings) -> None:
    """ValueError naming the field for anything wrong in ``s`` against ``cfg``, before
    anything compiles."""
    if not s.methods:
        raise ValueError("methods: expected at least one method")
    for name in s.methods:
        if name in BRAX:
            continue
        if not is_learner(cfg, name):
            raise ValueError(
                f"methods: {name!r} is neither a brax trainer {sorted(BRAX)} nor an estimator "
                f"with a [method.{name}] table in the config"
            )
    for field, names in (("budget", s.budgets), ("seeds", s.seeds), ("alpha0", s.alpha0),
                         ("grid", s.grids), ("option", s.options), ("fixed", s.fixed)):  # fmt: skip
        unknown = sorted(set(names) - set(s.methods))
        if unknown:
            raise ValueError(f"{field}: {unknown} not among the methods {list(s.methods)}")
    for name, steps in s.budgets.items():
        _positive_int(f"budget.{name}", steps)
    for name, n in s.seeds.items():
        _positive_int(f"seeds.{name}", n)
    for name, value in s.alpha0.items():
        if not (isinstance(value, int | float) and np.isfinite(value) and value > 0):
            raise ValueError(f"alpha0.{name}: expected a positive step size, got {value!r}")
    for name in s.options:
        if name not in BRAX:
            raise ValueError(f"option: {name} is a learner; set its options with --set")
    for name in s.methods:
        grid = s.grids.get(name, {})
        for option, values in grid.items():
            if not isinstance(values, list | tuple) or not values:
                raise ValueError(f"grid.{name}.{option}: expected a list of values, got {values!r}")
        if name in BRAX:  # brax's names are checked against its trainers (imports brax)
            peers_brax.check_options(name, {**s.options.get(name, {}), **grid})
        else:  # the estimator's own check of its options
            estimators.make(name, **(cfg.method[name].options | {k: v[0] for k, v in grid.items()}))
    for field in ("eval_keys", "checkpoints"):
        _positive_int(field, getattr(s, field))
    if _positive_int("num_evals", s.num_evals) < 2:
        raise ValueError(f"num_evals: expected at least 2 (start and end), got {s.num_evals}")
    if not (np.isfinite(s.tune_frac) and 0 < s.tune_frac <= 1):
        raise ValueError(f"tune_frac: expected a fraction in (0, 1], got {s.tune_frac}")
    if isinstance(s.extend, bool) or not isinstance(s.extend, int | np.integer) or s.extend < 0:
        raise ValueError(f"extend: expected an integer >= 0, got {s.extend!r}")
    tune.check_arguments(s.tune_seeds, s.factors, s.rule, s.margin, s.validate, s.worse_tol)


def per_step(problem, method) -> float:
    """Environment steps per executed step of a learner: steps_per_update / H."""
    return estimators.steps_per_update(method.make()[0], problem) / problem.H


def executed_steps(problem, method, budget: int, field: str) -> int:
    """The executed steps (a multiple of H) whose environment steps fit ``budget``."""
    steps = int(budget / per_step(problem, method)) // problem.H * problem.H
    if steps < problem.H:
        raise ValueError(f"{field}: {budget} environment steps is less than one update")
    return steps


def scorer(problem, eval_keys, episode: int):
    """score(thetas) for thetas (N, k, m) (or a pytree with that leading axis) -> (N,): the
    mean one-step cost of ``episode``-step evaluation passes over the E keys eval_keys (E, 2)."""
    n = len(eval_keys)

    def score(thetas):
        count = len(jax.tree.leaves(thetas)[0])
        th = jax.tree.map(lambda a: np.repeat(np.asarray(a), n, axis=0), thetas)
        keys = np.tile(np.asarray(eval_keys), (count, 1))
        cost = evaluation.evaluate(problem, th, keys, episode)[0]
        return np.asarray(cost).reshape(count, n).mean(axis=1)

    return score


def learner_curve(problem, method, keys, steps: int, checkpoints: int, score) -> dict:
    """A learner at ``method`` for ``steps`` executed steps, seed by seed (keys (S, 2)):
    {"steps" (E,) env steps, "cost" (S, E) (NaN rows: diverged seeds), "wall" (E,),
    "theta" (S, k, m) final (or that pytree), "diverged", "first_call_s", "steady_s",
    "compile_s"}, scored by ``score`` at the start and at ``checkpoints`` log-spaced
    updates."""
    estimator, optimizer = method.make()
    n_updates = steps // problem.H
    run_one = jax.jit(make_learner(estimator, optimizer, n_updates).run)
    ups = np.unique(np.geomspace(1, n_updates, checkpoints).round().astype(int)) - 1
    start_cost = score(jax.tree.map(lambda a: np.asarray(a)[None], problem.theta0))[0]
    costs, times, diverged, thetas = [], [], [], []
    for key in keys:
        begin = time.perf_counter()
        res = jax.block_until_ready(run_one(key, problem))
        times.append(time.perf_counter() - begin)
        hist = jax.tree.map(lambda a: np.asarray(a)[ups], res.theta_hist)
        costs.append(np.concatenate([[start_cost], score(hist)]))
        diverged.append(bool(res.diverged))
        thetas.append(res.theta)
    cost, bad = stats.without_diverged(np.stack(costs), diverged)
    steady = float(np.median(times[1:])) if len(times) > 1 else times[0]
    executed = np.concatenate([[0], (ups + 1) * problem.H])
    return {
        "steps": (executed * per_step(problem, method)).round().astype(int),
        "cost": cost,
        "wall": executed / steps * steady,
        "theta": jax.tree.map(lambda *a: np.stack(a), *thetas),
        "diverged": int(bad.sum()),
        "first_call_s": times[0],
        "steady_s": steady,
        "compile_s": max(times[0] - steady, 0.0),
    }


def tune_learner(name, cfg, problem, s: Settings, budget: int, progress_fn):
    """(MethodConfig at the choice, {"alpha0", "steps_per_run", "env_steps", "runs",
    "wall_s"}, tune.tune's result), or (MethodConfig, None, None) when ``name`` is in s.fixed:
    ``tune.tune`` around its alpha0 for s.tune_frac x ``budget`` env steps."""
    method = cfg.method[name]
    if name in s.alpha0:
        method = dataclasses.replace(method, alpha=float(s.alpha0[name]))
    if name in s.fixed:
        return method, None, None
    steps = executed_steps(problem, method, max(1, int(budget * s.tune_frac)), f"budget.{name}")
    tuned_cfg = dataclasses.replace(
        cfg, steps=steps, methods=(name,), method={**cfg.method, name: method}
    )
    seed = cfg.seed + tune.TUNE_SEED_OFFSET
    res = tune.tune(
        tuned_cfg, name, s.grids.get(name, {}), s.tune_seeds, s.factors, s.extend, seed,
        progress_fn, s.rule, s.margin, s.worse_tol, s.validate,
    )  # fmt: skip
    factor, c = per_step(problem, method), res["cost"]
    info = {
        "alpha0": method.alpha,
        "steps_per_run": round(steps * factor),
        "env_steps": round(c["sim_steps"] * factor),
        "runs": c["cells"] * s.tune_seeds + 2 * len(res["validation"]) * s.validate,
        "wall_s": c["wall_s"],
    }
    return dataclasses.replace(method, alpha=res["alpha"], options=res["options"]), info, res


def tuning_record(info: dict | None, res: dict | None) -> dict | None:
    """What peers.json says of a method's tuning: ``info`` (its cost) and the search's
    choice score, grid, rule, margin, cells (every step size, per-seed costs), edges and
    validation."""
    if info is None:
        return None
    edges = [{"options": o, "stable_to": a, "unstable_at": b} for o, a, b in res["edges"]]
    keep = ("score", "grid", "rule", "margin", "cells", "validation")
    return {**info, **{k: res[k] for k in keep}, "edges": edges}


def to_target(steps, cost, target: float) -> int | None:
    """The first of steps (E,) where the seed-mean of cost (S, E) is at or below target."""
    hit = np.flatnonzero(np.nanmean(cost, axis=0) <= target)
    return int(steps[hit[0]]) if hit.size else None


def budgets_of(cfg, problem, s: Settings) -> dict:
    """Method -> its budget in env steps (defaults: module docstring), each checked."""
    out = {}
    for name in s.methods:
        if name in BRAX:
            out[name] = int(s.budgets.get(name, BRAX[name].budget))
        else:
            method = cfg.method[name]
            out[name] = int(s.budgets.get(name, round(cfg.steps * per_step(problem, method))))
            executed_steps(problem, method, out[name], f"budget.{name}")
    return out


def evaluation_steps(cfg, problem) -> int:
    """The steps of an evaluation pass and of brax's episodes: ``experiment.eval_steps(cfg)``,
    or an episodic task's episode length L (one episode; brax's return is then minus L times
    the evaluation cost, :mod:`pgsd_jax.interop.brax.env`)."""
    episode = problem.task.episode
    return experiment.eval_steps(cfg) if episode is None else int(episode.length)


def benchmark(cfg, problem, thetas: dict) -> dict | None:
    """{"file": name, "scores": ...}: the task's own benchmark score (``benchmark_scores`` of
    its module: Gymnasium's or Playground's return, as ``pgsd run`` writes it) of each method's
    final linear policy ``thetas`` {method: (S, k, m)} and of the start; None for a task
    without one (or with ``env.score_episodes = 0``)."""
    scorer = getattr(envs.load(cfg.task), "benchmark_scores", None)
    scored = None if scorer is None else scorer(cfg, problem, thetas, None)
    return None if scored is None else {"file": scored[0], "scores": scored[1]}


def run_peers(cfg, s: Settings, progress_fn=None) -> tuple[dict, dict]:
    """Every method of ``s`` on ``cfg``'s task (module docstring). progress_fn(line), if given,
    gets a line of text per tuning setting and per method.

    Returns (record, arrays). record: task, seeds, eval_keys, episode, start_cost and per
    method {"kind", "seeds", "budget_env_steps" (of the final runs), "hyperparameters", "tuning"
    (:func:`tuning_record`; None when fixed), "final_cost" {"mean", "lo", "hi"} (95% CI over
    seeds), "final_cost_seeds", "diverged" (seeds), "method_wall_s" (tuning and final runs),
    timings}, "target" (PGSD's final mean) and "to_target" (env steps) when pgsd ran, and
    "benchmark" (:func:`benchmark`) for a task scored by its benchmark. arrays, per method
    M: M_steps (E,), M_cost (S, E), M_mean, M_lo, M_hi, M_wall (E,),
    M_theta (S, k, m) the final linear policies (not of PPO's MLPs); start_cost (), target ()
    when pgsd ran."""
    check(cfg, s)
    problem = experiment.build_problem(cfg)  # compiles nothing
    episode = evaluation_steps(cfg, problem)
    budgets = budgets_of(cfg, problem, s)  # before anything compiles
    eval_keys = jax.random.split(jax.random.PRNGKey(cfg.seed + 1), s.eval_keys)
    score = scorer(problem, eval_keys, episode)
    start_cost = float(score(jax.tree.map(lambda a: np.asarray(a)[None], problem.theta0))[0])
    record = {"task": cfg.task, "seeds": cfg.seeds, "eval_keys": s.eval_keys,
              "episode": episode, "start_cost": start_cost, "methods": {}}  # fmt: skip
    arrays = {"start_cost": np.float64(start_cost)}
    thetas = {}  # method -> (S, k, m): its final policies, for the benchmark's own score
    for name in s.methods:
        begin = time.perf_counter()
        n_seeds = int(s.seeds.get(name, cfg.seeds))
        if name in BRAX:
            hyper, info, res = peers_brax.tune_method(
                name, cfg, problem, s, budgets[name], eval_keys, episode, progress_fn
            )
            curve = peers_brax.curve(
                name, problem, n_seeds, budgets[name], eval_keys, episode, s, hyper
            )
            kind = "brax"
            if curve["evaluations"] < s.num_evals and progress_fn is not None:
                progress_fn(
                    f"[{name}] {curve['evaluations']} evaluations, not {s.num_evals}: an epoch "
                    "runs up to 2 x directions x an episode, more than the budget's spacing of "
                    "them (pgsd_jax.interop.brax.ars_evaluations)"
                )
        else:
            method, info, res = tune_learner(name, cfg, problem, s, budgets[name], progress_fn)
            steps = executed_steps(problem, method, budgets[name], f"budget.{name}")
            keys = experiment.seed_keys(dataclasses.replace(cfg, seeds=n_seeds))
            curve = learner_curve(problem, method, keys, steps, s.checkpoints, score)
            hyper, kind = {"alpha": method.alpha, **method.options}, "learner"
            curve["executed_steps"] = steps
        mean, lo, hi = stats.mean_ci(curve["cost"])
        arrays.update({f"{name}_{k}": curve[k] for k in ("steps", "cost", "wall")})
        if curve["theta"] is not None:
            arrays.update(theta_arrays(f"{name}_theta", curve["theta"]))
            thetas[name] = curve["theta"]
        arrays.update({f"{name}_mean": mean, f"{name}_lo": lo, f"{name}_hi": hi})
        final = curve["cost"][:, -1]
        m, lo_f, hi_f = stats.mean_ci_floats(final)
        record["methods"][name] = {
            "kind": kind,
            "seeds": n_seeds,
            "budget_env_steps": int(curve["steps"][-1]),
            "hyperparameters": hyper,
            "tuning": tuning_record(info, res),
            "final_cost": {"mean": m, "lo": lo_f, "hi": hi_f},
            "final_cost_seeds": files.json_safe([float(v) for v in final]),
            "method_wall_s": time.perf_counter() - begin,
            **{k: v for k, v in curve.items() if k not in ("steps", "cost", "wall", "theta")},
        }
        if progress_fn is not None:
            progress_fn(f"[{name}] final cost {m:.4e} ({lo_f:.4e}..{hi_f:.4e}) at {hyper}")
    if "pgsd" in s.methods:
        target = record["methods"]["pgsd"]["final_cost"]["mean"]
        record["target"] = target
        record["to_target"] = {
            name: to_target(arrays[f"{name}_steps"], arrays[f"{name}_cost"], target)
            for name in s.methods
        }
        arrays["target"] = np.float64(target)
    scored = benchmark(cfg, problem, thetas)
    if scored is not None:
        record["benchmark"] = scored
        if progress_fn is not None:
            progress_fn(f"scored {sorted(thetas)} by the benchmark ({scored['file']})")
    return record, arrays

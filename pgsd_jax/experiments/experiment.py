"""Running an experiment config: build the problem, learn with each method, save the results
(``results.npz`` and ``meta.json``, whose schema is :mod:`pgsd_jax.experiments.results`).

Seed i of every method starts from the same key, so all methods see the same control-noise
sequence (common random numbers across methods). Non-learning controllers (``lqr``, see
:mod:`pgsd_jax.learning.controllers`) write the same keys; their theta is their plan
(M_theta_hist has one entry) and they see the learners' noise.
"""

from __future__ import annotations

import contextlib
import functools
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from pgsd_jax import envs, estimators, files
from pgsd_jax._checks import check_array
from pgsd_jax.core import policy as policy_lib
from pgsd_jax.core.problem import Problem, make_problem
from pgsd_jax.experiments import provenance
from pgsd_jax.experiments.config import ExperimentConfig, MethodConfig, is_controller
from pgsd_jax.experiments.results import theta_arrays, theta_from_arrays
from pgsd_jax.learning import controllers, shard
from pgsd_jax.learning.evaluation import (
    evaluate_controller_steps,
    evaluate_seeds,
    positions,
)
from pgsd_jax.learning.learn import Result, finish, make_learner
from pgsd_jax.learning.seeds import over_seeds


def build_problem(cfg: ExperimentConfig, base: Problem | None = None) -> Problem:
    """The task's default problem with the config's [problem] overrides, validated.

    ``base``: the task's default problem for cfg.env, if already built. Problems made from one
    base share its task and cost functions (static parts of the pytree), so jitted functions
    compiled for one are reused for the others."""
    if base is None:
        base = envs.load(cfg.task).build(cfg.env)
    p = cfg.problem
    cost_params = dict(base.cost_params)
    for key, value in (("Q", p.Q), ("R", p.R)):
        if value is not None:
            width = base.task.n if key == "Q" else base.task.m
            shape = np.shape(value) if np.ndim(value) in (1, 2) else (width,)
            cost_params[key] = check_array(f"problem.{key}", value, shape)
    pick = lambda new, old: old if new is None else new  # noqa: E731
    task = base.task
    policy = cfg.policy.make(task.k, task.m)
    theta0, mask = pick(p.theta0, base.theta0), pick(p.mask, base.mask)
    try:
        if not policy_lib.is_linear(policy):
            init = policy.init(jax.random.PRNGKey(cfg.policy.seed))
            if policy_lib.has_linear_part(policy, init):  # the task's (or config's) controller
                theta0 = policy_lib.with_linear(policy, init, check_theta0(theta0, task))
                if mask is not None:
                    mask = check_array("mask", mask, (task.k, task.m))
            else:  # no linear part: the network's own start, every parameter free
                theta0, mask = init, None
        problem = make_problem(
            base.task,
            base.cost,
            H=pick(p.H, base.H),
            params=base.params,
            cost_params=cost_params,
            S=pick(p.S, base.S),
            theta0=theta0,
            mask=mask,
            noise_std=pick(p.noise_std, base.noise_std),
            diverge_cost=float(pick(p.diverge_cost, base.diverge_cost)),
            policy=policy,
        )
    except ValueError as err:  # name a field the config set as the config names it
        field = str(err).split(":", 1)[0]
        if getattr(p, field, None) is not None:
            raise ValueError(f"problem.{err}") from None
        raise
    if cfg.steps % problem.H:
        raise ValueError(
            f"steps: expected a multiple of H = {problem.H} (whole updates), got {cfg.steps}"
        )
    if cfg.native and "exact" in cfg.methods and task.jacobians is None:
        raise ValueError(
            f"methods: ['exact'] differentiates the simulator, and task {task.name!r} on "
            "env.backend = 'native' (MuJoCo C) gives no Jacobians (its Task has no "
            "jacobians); run it with env.backend = 'mjx'"
        )
    return problem


def check_theta0(theta0, task) -> jax.Array:
    """theta0 as a (k, m) array; ValueError naming theta0."""
    return check_array("theta0", theta0, (task.k, task.m), f"(k={task.k} features, m={task.m})")


def seed_keys(cfg: ExperimentConfig) -> jax.Array:
    """One PRNG key per seed, shared by every method."""
    return jax.random.split(jax.random.PRNGKey(cfg.seed), cfg.seeds)


def _chunk(n_updates: int) -> int:
    """The largest divisor of n_updates that is at most a tenth of it (progress granularity)."""
    target = max(1, n_updates // 10)
    return max(d for d in range(1, target + 1) if n_updates % d == 0)


def _method_key(method) -> tuple:
    """A hashable key of a MethodConfig's values (its options dict is not hashable) and of the
    estimator factory its name stands for now (an estimator registered again under the same
    name with ``replace=True`` must not reuse the learner compiled for the old one)."""
    options = tuple(sorted((k, _hashable(v)) for k, v in method.options.items()))
    factory = estimators.factory(method.name)
    return (method.name, method.alpha, method.optimizer, options, method.seed_batch, factory)


def _hashable(value):
    """A table option (e.g. the model estimator's ``scale``) as sorted (key, value) pairs; the
    factory takes either form."""
    if isinstance(value, dict):
        return tuple(sorted((k, _hashable(v)) for k, v in value.items()))
    return value


@functools.lru_cache(maxsize=64)
def _jitted(key: tuple, n_updates: int, mesh):
    """(init, advance) jitted and vmapped over seeds, one pair per method config, run length
    and mesh, so that cells differing only in the Problem's arrays (S, Q, noise_std, ...) or
    in their keys reuse one compilation instead of retracing fresh closures."""
    name, alpha, optimizer, options, seed_batch, _ = key
    method = MethodConfig(name, alpha, optimizer, dict(options), seed_batch)
    estimator, optimizer = method.make()
    learner = make_learner(estimator, optimizer, n_updates)
    # Every output (state and log) has the seed axis first; with a mesh, pin it sharded over
    # the seeds so that init's output and each chunk's output match advance's inputs exactly
    # (otherwise XLA may replicate leaves that do not depend on the key: a second compile).
    pinned = {} if mesh is None else {"out_shardings": shard.seed_sharding(mesh)}
    init = jax.jit(over_seeds(learner.init, seed_batch, mesh), **pinned)
    advance = jax.jit(over_seeds(learner.advance, seed_batch, mesh), static_argnums=2, **pinned)
    return init, advance


def learn(
    problem: Problem,
    method,
    keys,
    steps: int,
    progress=None,
    mesh=None,
    timing: dict | None = None,
):
    """Run one method over all seeds. Returns (Result as numpy arrays, wall seconds).

    keys: (seeds, 2). ``mesh`` (a :func:`pgsd_jax.learning.shard.seed_mesh`) shards the seed
    axis over
    its devices (padding dropped from the result, which is bit-identical to the unsharded run);
    None runs every seed on the first local device. ``progress(steps_done)`` is called once per
    chunk of updates, on the host, between jitted calls (never inside the scan or the seed
    vmap). ``timing``, if given, is filled with ``update_s``: seconds per update (all seeds at
    once) over the chunks after the first (which compiles), NaN when there is only one chunk."""
    n_updates = steps // problem.H
    chunk = _chunk(n_updates)
    key = _method_key(method)
    try:
        hash(key)
    except TypeError:  # an unhashable option value (configs from TOML are always hashable)
        init, advance = _jitted.__wrapped__(key, n_updates, mesh)
    else:
        init, advance = _jitted(key, n_updates, mesh)
    n = keys.shape[0]
    start = time.perf_counter()
    if mesh is None:
        # Commit the start state to its device: jit keys its cache on committedness, and every
        # later chunk gets committed arrays back, so an uncommitted first call would compile
        # twice.
        state = jax.device_put(init(keys, problem), jax.local_devices()[0])
        fetch = jax.device_get
    else:
        # Keys and problem are committed global arrays, so the start state is too (one compile).
        problem = shard.replicate(mesh, problem)
        state = init(shard.put(mesh, keys), problem)
        fetch = functools.partial(shard.get, n=n)
    logs, pending = [], None
    n_chunks = n_updates // chunk
    for i in range(n_chunks + 1):
        # Chunk i is queued (JAX dispatches asynchronously) before the host waits for chunk
        # i-1's log, so the device never idles between chunks.
        if i < n_chunks:
            state, log = advance(state, problem, chunk)
        if pending is not None:
            logs.append(fetch(pending))
            if i == 1:
                after_first = time.perf_counter()
            if progress:
                progress(i * chunk * problem.H)
        pending = log if i < n_chunks else None
    log = jax.tree.map(lambda *xs: np.concatenate(xs, axis=1), *logs)
    result = jax.device_get(finish(fetch(state), log))
    if timing is not None:
        rest = n_updates - chunk
        timing["update_s"] = (time.perf_counter() - after_first) / rest if rest else float("nan")
    return result, time.perf_counter() - start


def control(problem: Problem, method: MethodConfig, keys, steps: int, progress=None, horizon=None):
    """Run a non-learning controller over all seeds with the learners' noise (unsharded).

    horizon: steps its plan must cover (default ``steps``; more when an evaluation pass is
    longer than the run). Returns (Result as numpy arrays, wall seconds, the controller, its
    gains). Costs read NaN from the window where a seed's cost first exceeds
    ``problem.diverge_cost`` (as learners)."""
    controller = method.make_controller()
    start = time.perf_counter()
    gains = controller.plan(problem, max(steps, horizon or steps))
    n_updates = steps // problem.H
    run = jax.jit(
        jax.vmap(
            lambda key, problem, gains: controllers.execute(
                problem, controller, gains, key, n_updates
            ),
            in_axes=(0, None, None),
        )
    )
    cost, s = jax.device_get(run(keys, problem, gains))
    cost = np.array(cost)
    bad = ~np.isfinite(cost) | (cost > float(problem.diverge_cost))
    diverged = bad.any(axis=1)
    first = np.where(diverged, bad.argmax(axis=1) // problem.H * problem.H, -1)
    for i in np.flatnonzero(diverged):
        cost[i, first[i] :] = np.nan
    one = np.asarray(controller.theta(gains))
    theta = np.broadcast_to(one, (len(keys),) + one.shape)
    result = Result(
        cost=cost,
        s=np.asarray(s),
        theta=theta,
        theta_hist=theta[:, None],
        diverged=diverged,
        diverged_step=first.astype(np.int32),
    )
    if progress:
        progress(steps)
    return result, time.perf_counter() - start, controller, gains


def eval_steps(cfg: ExperimentConfig) -> int:
    """Steps of the evaluation run: the task config's ``eval_steps`` where it has one, else one
    pass of the task's path (``period``), else min(steps, 500)."""
    default = getattr(cfg.env, "period", min(cfg.steps, 500))
    return int(getattr(cfg.env, "eval_steps", default))


def eval_keys(cfg: ExperimentConfig) -> jax.Array:
    """One PRNG key per seed for the evaluation runs (shared by every method and the PD run)."""
    return jax.random.split(jax.random.PRNGKey(cfg.seed + 1), cfg.seeds)


def reference_arrays(cfg: ExperimentConfig, problem: Problem, mesh=None) -> dict:
    """pd_eval_cost (seeds,): the initial controller's evaluation, and pd_eval_costs
    (seeds, eval_steps) its one-step costs (one pass of a periodic task: the level a learner is
    compared with at the same point of the pass); pd_eval_xy (eval_steps+1, 2) and ref_xy
    (eval_steps+1, 2): its path (seed 0) and the desired one, where the task has positions."""
    n_eval = eval_steps(cfg)
    theta0 = jax.tree.map(lambda a: jnp.broadcast_to(a, (cfg.seeds,) + a.shape), problem.theta0)
    costs, pd_s = evaluate_seeds(problem, theta0, eval_keys(cfg), n_eval, mesh, per_step=True)
    arrays = {"pd_eval_cost": np.mean(costs, axis=-1), "pd_eval_costs": costs}
    ref = jax.vmap(problem.task.reference, (None, 0))(problem.params, jnp.arange(n_eval + 1))
    for name, value in (
        ("pd_eval_xy", positions(problem, pd_s[0])),
        ("ref_xy", positions(problem, np.asarray(ref))),
    ):
        if value is not None:
            arrays[name] = value
    return arrays


def method_arrays(
    cfg: ExperimentConfig,
    problem: Problem,
    name: str,
    progress=None,
    mesh=None,
    full: bool = True,
    evaluation: bool = True,
) -> tuple[dict, float, list[int], dict]:
    """Learn with method ``name`` over cfg's seeds (or run it, for a controller): (arrays named
    ``name_*`` as in results.npz, wall seconds, diverged seed numbers, meta: steps_per_update,
    n_params, update_time_ms).

    ``full=False`` leaves out the per-update and per-step histories (name_theta_hist,
    name_xy, the task's info); ``evaluation=False`` leaves out name_eval_cost and
    name_eval_xy. Controllers run unsharded."""
    method = cfg.method.get(name) or MethodConfig(name)
    keys = seed_keys(cfg)
    if is_controller(name):
        horizon = eval_steps(cfg) if evaluation else None
        result, wall, controller, gains = control(
            problem, method, keys, cfg.steps, progress, horizon
        )
        meta = {
            "steps_per_update": problem.H,  # the plant only; no update
            "n_params": controller.n_params(gains),
            "update_time_ms": None,
        }
    else:
        timing = {}
        result, wall = learn(problem, method, keys, cfg.steps, progress, mesh, timing)
        per_update = timing["update_s"]
        meta = {
            "steps_per_update": estimators.steps_per_update(method.make()[0], problem),
            "n_params": int(sum(np.sum(np.asarray(a)) for a in jax.tree.leaves(problem.mask))),
            "update_time_ms": None if np.isnan(per_update) else round(1e3 * per_update, 4),
        }
    arrays = {
        f"{name}_cost": result.cost,
        **theta_arrays(f"{name}_theta", result.theta),
        f"{name}_diverged": result.diverged,
        f"{name}_diverged_step": result.diverged_step,
    }
    if result.episode_cost is not None:  # episodic: the episodes that started, on any seed
        n_episodes = int(np.max(np.asarray(result.episode)) + 1)
        arrays[f"{name}_episode_cost"] = np.asarray(result.episode_cost)[:, :n_episodes]
        arrays[f"{name}_episode_len"] = np.asarray(result.episode_len)[:, :n_episodes]
    has_xy = problem.task.position is not None
    if full:
        arrays.update(theta_arrays(f"{name}_theta_hist", result.theta_hist))
        for key, value in (result.info or {}).items():  # the task's per-update record
            arrays[f"{name}_{key}"] = np.asarray(value)
        if has_xy:
            arrays[f"{name}_xy"] = positions(problem, result.s)
    if evaluation:
        if is_controller(name):
            cost, eval_s = jax.device_get(
                evaluate_controller_steps(
                    problem, controller, gains, eval_keys(cfg), eval_steps(cfg)
                )
            )
            eval_cost = np.mean(cost, axis=-1)
        else:
            eval_cost, eval_s = evaluate_seeds(
                problem, result.theta, eval_keys(cfg), eval_steps(cfg), mesh
            )
        arrays[f"{name}_eval_cost"] = eval_cost
        if has_xy:
            arrays[f"{name}_eval_xy"] = positions(problem, eval_s[0])
    return arrays, wall, np.flatnonzero(result.diverged).tolist(), meta


def run_experiment(cfg: ExperimentConfig, out: str | Path, mesh=None, progress_fn=None) -> dict:
    """Learn with every method of ``cfg``, write results.npz and meta.json under ``out``.

    ``mesh`` (see :func:`pgsd_jax.learning.shard.seed_mesh`) shards the seeds over its
    devices. ``progress_fn(method, steps_done, steps)``, if given, is called on the host after
    every chunk of updates of each method. Returns the arrays written to results.npz (diverged
    seeds: ``M_diverged`` and ``M_diverged_step``, also listed in meta.json).
    """
    out = Path(out)
    problem = build_problem(cfg)
    meta = {
        "config": cfg.to_dict(),
        "versions": provenance.versions(),
        "git_commit": provenance.git_commit(),
        "devices": [str(d) for d in (jax.devices() if mesh is None else mesh.devices.flat)],
        "wall_time_s": {},
        "diverged_seeds": {},
        "steps_per_update": {},
        "n_params": {},
        "update_time_ms": {},
    }
    arrays = reference_arrays(cfg, problem, mesh)
    for name in cfg.methods:
        chunk_done = None
        if progress_fn is not None:
            chunk_done = functools.partial(progress_fn, name, steps=cfg.steps)
        got, wall, bad, extra = method_arrays(cfg, problem, name, chunk_done, mesh)
        arrays.update(got)
        meta["wall_time_s"][name] = round(wall, 3)
        meta["diverged_seeds"][name] = bad
        for key, value in extra.items():
            meta[key][name] = value
    files.save_npz(out / "results.npz", arrays)
    files.save_json(out / "meta.json", meta)
    scorer = getattr(envs.load(cfg.task), "benchmark_scores", None)
    if scorer is not None:  # the benchmark's own evaluator (Gymnasium's env and reward)

        def logged(key):  # {method: its theta}: the final theta, the per-update theta_hist
            out = {}
            for m in cfg.methods:  # a controller (lqr) logs none
                with contextlib.suppress(KeyError):  # an array, or a pytree's dotted leaves
                    out[m] = theta_from_arrays(arrays, f"{m}_{key}")
            return out

        start = time.perf_counter()
        scored = scorer(cfg, problem, logged("theta"), logged("theta_hist"))
        if scored is not None:
            name, data = scored
            files.save_json(out / name, data)
            meta["score_time_s"] = round(time.perf_counter() - start, 3)
            files.save_json(out / "meta.json", meta)
    return arrays

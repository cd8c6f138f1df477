"""``pgsd suggest-s`` from a config: candidate sign matrices from three sources, validated by
learning (:mod:`pgsd_jax.analysis.sign_candidates` has the rules and the maths).

    structure  S read off the model where the task exposes it: a task module's
               ``structure_S(config)`` hook, or the MJCF task's actuator map
               (``envs.mjcf.structural_S``); tasks that expose none are skipped
    jacobian   exact forward-mode Jacobians along the initial policy's run
    probe      central differences of replays with each control perturbed by +-h (no model)
    user       any S given with ``candidates``

Every candidate then learns with PGSD on ``tune_seeds`` tuning seeds (root seed
``cfg.seed + 1000``, disjoint from the evaluation seeds) for ``tune_steps`` steps at the step
sizes alpha * 2^j, all in one compiled call; the config's S learns beside them as a reference,
and the initial policy (step size 0) gives the cost a candidate must beat to count as learned.
Candidates are sign matrices; they learn with the config's S's scale per control (its largest
|entry| in each column), so that the config's step size means the same for all.
"""

from __future__ import annotations

import time

import jax
import numpy as np

from pgsd_jax import envs, stats
from pgsd_jax.analysis import gradient_error, sign_candidates, theorem1
from pgsd_jax.experiments import experiment
from pgsd_jax.experiments.config import ExperimentConfig
from pgsd_jax.experiments.procedures.tune import TUNE_SEED_OFFSET


def structure_S(cfg: ExperimentConfig) -> np.ndarray | None:
    """The sign matrix the task's model structure gives, or None where the task exposes none:
    the task module's ``structure_S(env_config)`` hook if it has one, else the actuator map of
    a task with ``load_native``, ``structure`` and ``structural_S`` (the MJCF task)."""
    module = envs.load(cfg.task)
    hook = getattr(module, "structure_S", None)
    if callable(hook):
        return np.sign(np.asarray(hook(cfg.env), np.float64))
    if all(
        callable(getattr(module, a, None)) for a in ("load_native", "structure", "structural_S")
    ):
        st = module.structure(module.load_native(cfg.env), getattr(cfg.env, "joints", ()))
        return np.sign(np.asarray(module.structural_S(st), np.float64))
    return None


def _weighed_field(problem) -> str:
    cp = problem.cost_params
    for key in ("Q", "W"):
        if isinstance(cp, dict) and key in cp:
            return f"problem.{key}"
    return "the cost"


def check_candidate(S, n: int, m: int, field: str = "candidate") -> np.ndarray:
    """A user's candidate S as a float (n, m) array; ValueError naming ``field`` otherwise."""
    try:
        arr = np.asarray(S, np.float64)
    except (TypeError, ValueError):
        raise ValueError(
            f"{field}: expected a matrix (n={n} states, m={m} controls), got {S!r}"
        ) from None
    if arr.shape != (n, m):
        raise ValueError(
            f"{field}: expected shape (n={n} states, m={m} controls), got shape {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{field}: expected finite entries, got {arr.tolist()}")
    return arr


def suggest(
    cfg: ExperimentConfig,
    *,
    windows: int = 20,
    steps: int | None = None,
    perturb: float | None = None,
    sources=sign_candidates.SOURCES,
    keep: float = 0.5,
    threshold: float = 0.7,
    candidates=(),
    alpha: float | None = None,
    factors=(-2, -1, 0),
    tune_seeds: int = 5,
    tune_steps: int | None = None,
    seed: int | None = None,
    progress_fn=None,
) -> dict:
    """Candidates from ``sources`` (and ``candidates``, each (n, m)), validated and ranked.

    windows: Jacobian windows per seed (cfg.seeds seeds) spread over ``steps`` steps of the
    initial policy (default one evaluation pass); perturb: the probes' step h (default the
    control noise std, 0.01 where it is 0); alpha: PGSD's step size (default the config's
    [method.pgsd] alpha), tried at alpha * 2^j for j in ``factors``; tune_seeds, tune_steps
    (default one evaluation pass), seed (default cfg.seed + 1000): the validation runs.

    Returns {"candidates": [dict per candidate, best first: S, S_used, source, sources, rules,
    alpha, cost, ci, diverged, learned, descent, is_config (the config's S on the weighed
    rows)], "reference": the config's S,
    "initial": (mean, lo, hi) final cost of the initial policy, "message": None or why no
    candidate learned, "warnings": [str], "skipped": {source: why}, "how": {source: str},
    "settings": dict, "sim_steps": int, "wall_s": float, "problem": Problem}."""
    start = time.perf_counter()
    problem = experiment.build_problem(cfg)
    n, m = problem.task.n, problem.task.m
    rows = theorem1.cost_rows(problem)
    if not rows.any():
        raise ValueError(
            f"{_weighed_field(problem)}: no state is weighed by the cost (every weight is 0); "
            "S has no effect on PGSD, so there is nothing to suggest"
        )
    for name, value in (("windows", windows), ("tune_seeds", tune_seeds)):
        if not isinstance(value, int) or isinstance(value, bool) or value < 1:
            raise ValueError(f"{name}: expected a positive integer, got {value!r}")
    sources = tuple(sources)
    unknown = [s for s in sources if s not in sign_candidates.SOURCES]
    if unknown:
        raise ValueError(
            f"sources: unknown {unknown}; expected some of {list(sign_candidates.SOURCES)}"
        )
    given = [check_candidate(S, n, m, f"candidate {i + 1}") for i, S in enumerate(candidates)]
    if not sources and not given:
        raise ValueError("sources: expected at least one source or a given candidate")
    if not 0 < keep <= 1:
        raise ValueError(f"keep: expected a fraction in (0, 1], got {keep}")
    factors = sorted({float(f) for f in factors})
    if not factors:
        raise ValueError("factors: expected at least one exponent j of alpha * 2^j")
    if alpha is None:
        method = cfg.method.get("pgsd")
        if method is None or method.alpha is None:
            raise ValueError("alpha: the config has no [method.pgsd] step size; give one")
        alpha, optimizer = float(method.alpha), method.optimizer
    else:
        optimizer = cfg.method["pgsd"].optimizer if "pgsd" in cfg.method else "sgd"
    if not (np.isfinite(alpha) and alpha > 0):
        raise ValueError(f"alpha: expected a positive step size, got {alpha}")
    noise = np.asarray(problem.noise_std, np.float64)
    h = perturb if perturb is not None else np.where(noise > 0, noise, 0.01)
    if not np.all(np.asarray(h) > 0):
        raise ValueError(f"perturb: expected a positive step, got {perturb}")
    tune_steps = tune_steps or experiment.eval_steps(cfg)
    n_updates = tune_steps // problem.H
    if n_updates < 1:
        raise ValueError(f"tune_steps: expected at least H = {problem.H} steps, got {tune_steps}")
    seed = cfg.seed + TUNE_SEED_OFFSET if seed is None else seed

    found, skipped, how, msgs, jac = [], {}, {}, [], None
    if "structure" in sources:
        S0 = structure_S(cfg)
        if S0 is None:
            skipped["structure"] = f"task {cfg.task!r} exposes no model structure"
        else:
            found.append(("structure", "model", check_candidate(S0, n, m, "structure S")))
            how["structure"] = "the model's actuator map"
    need = [s for s in ("jacobian", "probe") if s in sources]
    if need:
        steps = steps or experiment.eval_steps(cfg)
        states = gradient_error.suggest_windows(problem, experiment.seed_keys(cfg), windows, steps)
        for source in need:
            ds_du, how[source] = gradient_error.window_jacobians(
                problem, states, None if source == "jacobian" else h
            )
            if not np.all(np.isfinite(ds_du)):
                skipped[source] = "non-finite Jacobians (a window diverged)"
                continue
            cands, warns = sign_candidates.jacobian_candidates(ds_du, rows, keep, threshold)
            if jac is None:
                jac, msgs = ds_du, warns
            found += [(source, rule, S) for rule, S in cands.items()]
            if progress_fn:
                progress_fn(f"{source}: {how[source]} ({time.perf_counter() - start:.1f} s)")
    found += [("user", "given", S) for S in given]
    cands = sign_candidates.merge(found)
    if not cands:
        raise ValueError(f"no candidate: every source was skipped ({skipped}) or gave S = 0")

    S_ref = np.asarray(problem.S, np.float64)
    col = np.abs(S_ref).max(axis=0)
    col = np.where(col > 0, col, 1.0)
    stack = np.stack([c.S * col for c in cands] + [S_ref])
    alphas = np.asarray([0.0] + [alpha * 2.0**f for f in factors])
    keys = jax.random.split(jax.random.PRNGKey(seed), tune_seeds)
    t0 = time.perf_counter()
    cost, diverged = sign_candidates.learn_candidates(
        problem, stack, alphas, keys, n_updates, optimizer
    )
    if progress_fn:
        progress_fn(
            f"validation: {len(stack)} S x {len(alphas)} step sizes x {tune_seeds} seeds x "
            f"{n_updates * problem.H} steps in {time.perf_counter() - t0:.1f} s"
        )
    initial = sign_candidates.final_costs(cost[-1, 0])  # step size 0: the initial policy, per seed
    descent = [
        np.nan if jac is None else sign_candidates.descent_fraction(jac, s, rows) for s in stack
    ]
    ranked, order = sign_candidates.rank(cost[:, 1:], diverged[:, 1:], alphas[1:], initial, descent)
    sign_ref = np.sign(S_ref)

    def entry(i, c: sign_candidates.Candidate | None):
        r = ranked[i]
        S = sign_ref if c is None else c.S
        out = {
            "S": S.tolist(),
            "S_used": stack[i].tolist(),
            "cost": r.cost,
            "ci": [r.ci[0], r.ci[1]],
            "diverged": r.diverged,
            "alpha": r.alpha,
            "learned": r.learned,
            "descent": descent[i],
        }
        if c is not None:
            out |= {
                "source": c.sources[0],
                "sources": list(c.sources),
                "rules": list(c.rules),
                "is_config": bool(np.array_equal(S[rows], sign_ref[rows])),
            }
        return out

    ordered = [int(i) for i in order if i < len(cands)]
    out = [entry(i, cands[i]) for i in ordered]
    message = None
    if not out[0]["learned"]:
        message = sign_candidates.why_none_learned(
            [ranked[i] for i in ordered], initial, tune_seeds
        )
    return {
        "candidates": out,
        "reference": entry(len(cands), None),
        "initial": tuple(float(x) for x in stats.mean_ci(initial)),
        "message": message,
        "warnings": msgs,
        "skipped": skipped,
        "how": how,
        "settings": {
            "alpha": alpha,
            "factors": factors,
            "tune_seeds": tune_seeds,
            "tune_steps": n_updates * problem.H,
            "seed": seed,
            "windows": windows,
            "window_seeds": cfg.seeds,
            "final_fraction": sign_candidates.FINAL_FRACTION,
        },
        "sim_steps": int(stack.shape[0] * len(alphas) * tune_seeds * n_updates * problem.H),
        "wall_s": time.perf_counter() - start,
        "problem": problem,
    }

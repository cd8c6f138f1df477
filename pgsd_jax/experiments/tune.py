"""``pgsd tune``: step sizes (and estimator options) by a procedure, not by hand.

The paper hand-optimised every free parameter "to give the fastest convergence that didn't
cause any divergence issues". Here that is a grid search:

    alphas   alpha0 * 2^j, j = -3..3 (alpha0: the config's step size; --factors changes the j)
    options  the product of the --grid values, e.g. --grid sigma=0.03,0.1,0.3 --grid K=5,20
    cells    every (alpha, options), each run on --seeds tuning seeds for the config's steps
    score    the mean one-step cost over the whole run (the area under the learning curve: low
             when the cost falls fast and stays low), averaged over seeds
    stable   below the smallest step size at which a tuning seed diverged, and not the largest
             of those (a margin: the final run has more seeds than the tuning)
    bracket  if the best alpha below the first divergence is the largest or smallest tried (or
             even the smallest diverged), the grid extends by as many factors of 2 on that side
             (at most --extend times)
    refine   then the same number of step sizes in quarter octaves (2^(1/4)) around that best
    choice   the lowest score among stable cells (after refining), over all option settings

Tuning seeds come from root seed ``cfg.seed + 1000`` (``--seed``), not the experiment's, so the
final run is not scored on the seeds it was tuned on. All alphas of one option setting share one
compiled learner: ``optax.inject_hyperparams`` makes the learning rate part of the optimiser
state, and (alpha, seed) pairs are vmapped. ``--write`` puts the choice into the config's
``[method.NAME]`` table with a comment saying how it was chosen.
"""

from __future__ import annotations

import itertools
import re
import time
import tomllib
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax

from pgsd_jax import estimators, files
from pgsd_jax.experiments import experiment
from pgsd_jax.learning.learn import finish, make_learner

TUNE_SEED_OFFSET = 1000
COMMENT = "# tune: "


def grid_learner(problem, method, options: dict, n_updates: int):
    """A jitted function (alphas (A,), keys (S, 2)) -> (cost (A, S, T), diverged (A, S)) running
    ``method`` with ``options`` at every step size in one compiled call."""
    estimator = estimators.make(method.name, **options)
    base = optax.sgd if method.optimizer == "sgd" else optax.adam
    learner = make_learner(estimator, optax.inject_hyperparams(base)(learning_rate=1.0), n_updates)

    def one(alpha, key, problem):
        state = learner.init(key, problem)
        hyper = dict(state.opt_state.hyperparams)
        hyper["learning_rate"] = jnp.asarray(alpha, hyper["learning_rate"].dtype)
        state = state._replace(opt_state=state.opt_state._replace(hyperparams=hyper))
        state, log = learner.advance(state, problem, n_updates)
        result = finish(state, log)
        return result.cost, result.diverged

    batched = jax.vmap(jax.vmap(one, (None, 0, None)), (0, None, None))
    return jax.jit(lambda alphas, keys: batched(alphas, keys, problem))


def scores(cost, diverged):
    """(score (A,), diverged seeds (A,)): mean cost over run and seeds; inf where any diverged."""
    cost = np.asarray(cost, np.float64)
    n_bad = np.asarray(diverged).sum(axis=1)
    with np.errstate(invalid="ignore"):
        score = np.where(n_bad > 0, np.inf, cost.mean(axis=(1, 2)))
    return score, n_bad


def parse_grid(items) -> dict[str, list]:
    """['sigma=0.1,0.3', 'K=5,10'] -> {'sigma': [0.1, 0.3], 'K': [5, 10]} (ints stay ints)."""
    grid = {}
    for item in items:
        if "=" not in item:
            raise ValueError(f"--grid: expected NAME=V1,V2,... (e.g. sigma=0.1,0.3), got {item!r}")
        key, text = item.split("=", 1)
        values = []
        for v in text.split(","):
            try:
                values.append(tomllib.loads(f"v = {v.strip()}")["v"])
            except tomllib.TOMLDecodeError:
                values.append(v.strip())
        grid[key.strip()] = values
    return grid


def pick(tried: dict, margin: bool = True) -> float | None:
    """The exponent with the lowest score among stable ones, or None. tried: exponent ->
    (alpha, score, diverged seeds). Stable: below the smallest step size at which any tuning
    seed diverged and, with ``margin``, not the largest of those (against seeds the tuning did
    not see); all are stable when none diverged."""
    exps = sorted(tried)
    bad = [j for j in exps if tried[j][2] > 0]
    ok = exps if not bad else [j for j in exps if j < bad[0]][: -1 if margin else None]
    return min(ok, key=lambda j: tried[j][1]) if ok else None


def tune(cfg, name: str, grid: dict, seeds: int, factors, extend: int, seed: int, progress_fn=None):
    """Run the grid for method ``name`` of ``cfg`` (module docstring). Returns a dict with the
    choice ("alpha", "options", "score") and "rows": (alpha, options, score, diverged, chosen
    candidate) per cell. grid: option name -> values; factors: exponents j of alpha0 * 2^j.
    ``progress_fn(line)``, if given, gets a line of text after each option setting."""
    method = cfg.method[name]
    problem = experiment.build_problem(cfg)
    n_updates = cfg.steps // problem.H
    keys = jax.random.split(jax.random.PRNGKey(seed), seeds)
    factors = sorted(float(f) for f in factors)
    width = len(factors)
    fine = [(i - (width - 1) / 2) / 4 for i in range(width)]  # quarter octaves, same block size
    rows, best_rows = [], []
    names = list(grid)
    for combo in itertools.product(*(grid[k] for k in names)):
        options = dict(method.options) | dict(zip(names, combo, strict=True))
        start = time.perf_counter()
        run = grid_learner(problem, method, options, n_updates)
        tried: dict[float, tuple] = {}

        def evaluate(exps, run=run, tried=tried):
            alphas = method.alpha * 2.0 ** np.asarray(exps, np.float64)
            score, n_bad = scores(*jax.device_get(run(jnp.asarray(alphas), keys)))
            for e, a, sc, bad in zip(exps, alphas, score, n_bad, strict=True):
                tried.setdefault(e, (float(a), float(sc), int(bad)))

        evaluate(factors)
        for _ in range(extend):  # bracket the optimum
            best, exps = pick(tried, margin=False), sorted(tried)
            if best is not None and best == exps[-1]:
                evaluate([exps[-1] + i for i in range(1, width + 1)])
            elif best is None or best == exps[0]:  # best at the bottom, or all diverged
                evaluate([exps[0] - i for i in range(width, 0, -1)])
            else:
                break
        best = pick(tried, margin=False)
        if best is not None:  # refine around it in quarter octaves, then keep the margin
            evaluate([best + f for f in fine])
            best = pick(tried)
        for j in sorted(tried):
            rows.append(tried[j][:1] + (options,) + tried[j][1:] + (j == best,))
        if best is not None:
            best_rows.append((tried[best][0], options, tried[best][1]))
        if progress_fn is not None:
            progress_fn(
                f"[{name}] {format_options(dict(zip(names, combo, strict=True))) or 'alpha only'}: "
                f"{len(tried)} step sizes x {seeds} seeds in {time.perf_counter() - start:.1f} s"
            )
    if not best_rows:
        raise ValueError(
            f"tune: every setting of {name} diverged on some seed; widen the grid (--factors)"
        )
    alpha, options, score = min(best_rows, key=lambda r: r[2])
    return {"alpha": alpha, "options": options, "score": score, "rows": rows, "grid": grid}


def format_options(options: dict) -> str:
    return ", ".join(f"{k} = {_toml_value(v)}" for k, v in options.items())


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        text = f"{v:.6g}"
        return text if any(c in text for c in ".ein") else text + ".0"  # stays a TOML float
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise ValueError(f"tune: cannot write {v!r} to TOML")


def write_method_table(path: str | Path, name: str, values: dict, comment: list[str]) -> None:
    """Set ``values`` in the ``[method.NAME]`` table of the TOML file at ``path``, keeping its
    other keys and the rest of the file; replace the ``# tune:`` comment above the table by
    ``comment`` (or append the table when it is missing). A text edit: tomllib cannot write."""
    path = Path(path)
    lines = path.read_text().splitlines()
    header = re.compile(rf"^\[method\.{re.escape(name)}\]\s*(#.*)?$")
    start = next((i for i, line in enumerate(lines) if header.match(line.strip())), None)
    new_comment = [COMMENT + c for c in comment]
    if start is None:
        body = [f"{k} = {_toml_value(v)}" for k, v in values.items()]
        lines += [""] + new_comment + [f"[method.{name}]"] + body
    else:
        end = next(
            (i for i in range(start + 1, len(lines)) if lines[i].lstrip().startswith("[")),
            len(lines),
        )
        top = start
        while top > 0 and lines[top - 1].startswith(COMMENT):
            top -= 1
        body, done = [], set()
        for line in lines[start + 1 : end]:
            key = line.split("=", 1)[0].strip() if "=" in line else None
            if key in values:
                body.append(f"{key} = {_toml_value(values[key])}")
                done.add(key)
            else:
                body.append(line)
        extra = [f"{k} = {_toml_value(v)}" for k, v in values.items() if k not in done]
        insert_at = len(body)  # new keys go before the table's trailing blank lines
        while insert_at > 0 and not body[insert_at - 1].strip():
            insert_at -= 1
        body[insert_at:insert_at] = extra
        lines = lines[:top] + new_comment + [lines[start]] + body + lines[end:]
    files.write_atomic(path, ("\n".join(lines) + "\n").encode())

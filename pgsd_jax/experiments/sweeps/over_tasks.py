"""Statistics over tasks: ``pgsd table DIR --aggregate``.

:func:`aggregate` scores every seed per task between the PD start (0, the mean
``pd_eval_cost``) and the best method's mean final cost (1) and summarises the scores over
seeds and tasks with rliable (:mod:`pgsd_jax.analysis.aggregate`: IQM with stratified bootstrap
intervals, probability of improvement, performance profile). A method is a value of the ``--by``
keys (default ``method``); each (task, method) must be one cell. The cells are read as the
summary table reads them (:mod:`pgsd_jax.experiments.sweeps.table`).
"""

from __future__ import annotations

import textwrap
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pgsd_jax import stats
from pgsd_jax.analysis import aggregate as agg
from pgsd_jax.experiments.sweeps import table
from pgsd_jax.experiments.sweeps.store import Store
from pgsd_jax.plotting import sweeps as sweep_plot


@dataclass
class Aggregate:
    """The scores of a store and their summary (pgsd_jax.analysis.aggregate.Summary).

    tasks: labels; methods: labels; pd: {task: PD start cost}; best: {task: (method, mean final
    cost)}; seeds: {task: seeds per cell}; used: seeds per (method, task) in the matrices;
    cells: {(task, method): cell name}; summary."""

    tasks: list
    methods: list
    pd: dict
    best: dict
    seeds: dict
    used: int
    cells: dict
    summary: agg.Summary


def aggregate(
    root: str | Path,
    where: dict | None = None,
    by: list[str] | None = None,
    reps: int = agg.REPS,
    seed: int = 0,
) -> Aggregate:
    """Score every seed of every (task, method) cell of a store and summarise (module docstring).

    Each method's matrix holds the first n seeds of every task, n the fewest seeds a cell has
    (seed i starts from the same key in every cell, so the methods still share their noise);
    seeds left out are reported in ``seeds``. ValueError for fewer than two methods, a method
    missing on a task, two cells for one (task, method), or a task without a PD evaluation."""
    store = Store(root)
    items = table.select(table.entries(root), where or {})
    by = by or ["method"]
    known = set().union(*(e.keys for e in items))
    for key in by:
        if key not in known:
            raise ValueError(f"--by: unknown key {key!r}; expected one of {sorted(known)}")
    labels = table.task_labels(items)
    tasks = list(dict.fromkeys(labels[table.task_id(e)] for e in items))
    methods = list(dict.fromkeys(table.label(e, by) for e in items))
    if len(methods) < 2:
        raise ValueError(
            f"method: an aggregate compares methods, but the cells selected hold one "
            f"({methods[0]!r} by {by}); select at least two methods (--where, --by)"
        )
    cells: dict = {}
    for e in items:
        cells.setdefault((labels[table.task_id(e)], table.label(e, by)), []).append(e)
    for (task, method), group in cells.items():
        if len(group) > 1:
            differ = [k for k in table.varying(group) if k not in by]
            raise ValueError(
                f"--by {','.join(by)}: task {task!r} has {len(group)} cells of {method!r} "
                f"({[e.name for e in group]}), differing in {differ}; add one of those keys to "
                f"--by or select one with --where"
            )
    for task in tasks:
        missing = [m for m in methods if (task, m) not in cells]
        if missing:
            raise ValueError(
                f"task: {task!r} has no cell of {missing}; every method must run on every task "
                "(select tasks or methods with --where)"
            )
    finals, pd, seeds = {}, {}, {}
    for task in tasks:
        pd_costs = []
        for method in methods:
            e = cells[(task, method)][0]
            arrays, meta = store.load(e.hash)
            finals[(task, method)] = table.final_costs(arrays, e.method, meta["config"])
            seeds.setdefault(task, set()).add(len(finals[(task, method)]))
            if "pd_eval_cost" in arrays:
                pd_costs.append(float(np.mean(arrays["pd_eval_cost"])))
        if not pd_costs:
            raise ValueError(
                f"task {task!r}: no cell holds pd_eval_cost (swept with evaluate = false?); the "
                "aggregate's score 0 is the PD controller's evaluation cost"
            )
        pd[task] = float(np.mean(pd_costs))
    used = min(n for task in tasks for n in seeds[task])
    if used < 2:
        raise ValueError(
            f"seeds: the aggregate's bootstrap needs at least 2 seeds per cell, got cells of "
            f"{ {t: sorted(v) for t, v in seeds.items()} } seeds"
        )
    scores = {m: np.zeros((used, len(tasks))) for m in methods}
    diverged = {m: np.zeros(len(tasks), int) for m in methods}
    best = {}
    for j, task in enumerate(tasks):
        means = {m: stats.mean_ci(finals[(task, m)])[0] for m in methods}
        finite = {m: v for m, v in means.items() if np.isfinite(v)}
        if not finite:
            raise ValueError(
                f"task {task!r}: every seed of every method diverged; nothing to score"
            )
        b = min(finite, key=finite.get)
        best[task] = (b, float(finite[b]))
        for m in methods:
            try:
                x, bad = agg.normalised_scores(finals[(task, m)][:used], pd[task], finite[b])
            except ValueError as err:
                raise ValueError(f"task {task!r}: {err}") from None
            scores[m][:, j], diverged[m][j] = x, int(bad.sum())
    summary = agg.summarise(scores, tasks, diverged, reps=reps, seed=seed)
    names = {k: [e.name for e in v][0] for k, v in cells.items()}
    return Aggregate(tasks, methods, pd, best, {t: sorted(v) for t, v in seeds.items()}, used,
                     names, summary)  # fmt: skip


def aggregate_text(a: Aggregate) -> str:
    """The aggregate as text: tasks with their PD start and best method, IQM with both
    intervals and the diverged seeds per method, and P(row > column) for every pair."""
    s = a.summary
    n = len(a.tasks)
    head = (
        f"Aggregate over {n} task{'s' * (n != 1)} x {a.used} seeds per method. Score of a seed: "
        "(PD cost - final cost) / (PD cost - best method's mean final cost): 0 = the initial PD "
        f"controller, 1 = the best method; a diverged seed scores {agg.FLOOR:g} (lower scores are "
        f"clipped to it). Intervals: 95%, stratified bootstrap, {s.reps} replicates, seed {s.seed} "
        "(rliable)."
    )
    lines = [*textwrap.wrap(head, 100), ""]
    body = []
    for t in a.tasks:
        kept = "" if a.seeds[t] == [a.used] else f" (cells have {a.seeds[t]}; first {a.used} used)"
        body.append([t, f"{a.pd[t]:.3e}", f"{a.best[t][0]} {a.best[t][1]:.3e}",
                     f"{a.used}{kept}"])  # fmt: skip
    lines += table.aligned(["task", "PD cost (score 0)", "best method (score 1)", "seeds"], body)
    lines.append("")
    body = []
    for m in a.methods:
        point, lo, hi = s.iqm[m]
        _, tlo, thi = s.iqm_tasks[m]
        div = s.diverged[m]
        body.append([m, f"{point:.3f}", f"{lo:.3f}..{hi:.3f}", f"{tlo:.3f}..{thi:.3f}",
                     f"{int(div.sum())}/{a.used * n}"])  # fmt: skip
    lines += table.aligned(
        ["method", "IQM", "95% CI over seeds", "over seeds and tasks", "diverged"], body
    )
    lines += ["", "Probability of improvement P(row > column), mean over tasks, 95% CI:", ""]
    body = []
    for x in a.methods:
        row = [x]
        for y in a.methods:
            if x == y:
                row.append("-")
            else:
                p, lo, hi = s.improvement[(x, y)]
                row.append(f"{p:.2f} ({lo:.2f}..{hi:.2f})")
        body.append(row)
    lines += table.aligned(["P(row > col)", *a.methods], body)
    return "\n".join(lines)


def profile_figure(a: Aggregate, out: str | Path) -> Path:
    """Write the performance profile of ``a`` to ``out`` (png); returns the path."""
    s = a.summary
    title = (
        f"performance profile: {len(a.tasks)} task(s) x {a.used} seeds per method\n"
        f"{', '.join(a.tasks)}; 95% stratified bootstrap bands"
    )
    return sweep_plot.save(sweep_plot.profile_figure(s.taus, s.profiles, s.bands, title), out)

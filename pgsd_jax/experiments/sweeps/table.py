"""Reading a sweep's store back: summary tables, and the arrays of its figures (drawn by
:mod:`pgsd_jax.plotting.sweeps`; nothing recomputed).

Every finished cell (pgsd_jax.experiments.sweeps.store) is an :class:`Entry`. Its *keys* are the
sweep's
axes as named there (``method``, ``alpha``, ``H``, ...) plus a flat view of its config:
``task``, ``seeds``, ``steps``, ``seed``, ``method``, ``alpha``, ``optimizer``, the method's
options by name (a table option's entries also as ``OPTION.KEY``, e.g. ``scale.body_mass``),
the [problem] overrides by name (``H``, ``S``, ...) and ``env.FIELD``. Plots and tables select
cells by these keys (``--where alpha=10``) and label or pool lines by them (``--by``).

Final cost of a seed: its mean one-step cost over the last P steps, P = one pass of the task's
path (the env's ``period``, else min(steps, 500)), as ``pgsd run`` reports it; the table gives
the mean over non-diverged seeds and its t-based 95% CI (pgsd_jax.stats).

A *task* is the cells that share ``task``, ``Q``, ``R``, ``noise_std`` and every ``env.*`` key
(the same system, noise and cost; TASK_KEYS). Speed, per cell: steps to target, the step after
which its 20-step binned cost stays below the task's common target, TARGET_FACTOR (2) times the
lowest mean final cost among the task's learning cells in the table (a controller such as lqr,
with no step size, is timed but sets no target unless the task has only controllers;
pgsd_jax.stats.time_to_target), mean and CI over the seeds that reach it, with the count that
never do (n/a); and the mean cost over the run (the area under the curve over its length).

Statistics over tasks (``pgsd table DIR --aggregate``) are
:mod:`pgsd_jax.experiments.sweeps.over_tasks`.
"""

from __future__ import annotations

import textwrap
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pgsd_jax import stats
from pgsd_jax.experiments.provenance import canonical
from pgsd_jax.experiments.sweeps.spec import show
from pgsd_jax.experiments.sweeps.store import Store
from pgsd_jax.plotting import curves as plot
from pgsd_jax.plotting import sweeps as sweep_plot

BIN = 20
TARGET_FACTOR = stats.TARGET_FACTOR


@dataclass
class Entry:
    """A finished cell: hash, name, its keys (see the module docstring) and its record."""

    hash: str
    name: str
    keys: dict
    record: dict

    @property
    def method(self) -> str:
        return self.keys["method"]


def flat_keys(config: dict) -> dict:
    """The flat view of a one-method config dict (see the module docstring)."""
    out = {k: config[k] for k in ("task", "seeds", "steps", "seed")}
    method = config["methods"][0]
    settings = config["method"][method]
    out.update(method=method, alpha=settings["alpha"], optimizer=settings["optimizer"])
    for key, value in settings.get("options", {}).items():
        out[key] = value
        if isinstance(value, dict):  # a table option: each entry by a dotted key too
            out.update({f"{key}.{k}": v for k, v in value.items()})
    for key, value in (config.get("problem") or {}).items():
        if value is not None:
            out[key] = value
    for key, value in (config.get("env") or {}).items():
        out[f"env.{key}"] = value
    return out


def entries(root: str | Path) -> list[Entry]:
    """Every finished cell of the store, in the order they were first logged as done."""
    store = Store(root)
    if not store.root.is_dir():
        raise ValueError(f"store: no such directory {str(root)!r}")
    out = []
    for h, rec in store.done().items():
        keys = flat_keys(rec["config"])
        if rec.get("tune"):  # a cell tuned by `[sweep] tune` ran at the chosen step size
            keys["alpha"] = rec["tune"]["alpha"]
        keys.update(rec.get("axes") or {})
        out.append(Entry(h, rec.get("name", h), keys, rec))
    if not out:
        raise ValueError(f"store: no finished cells in {str(root)!r} (no done line in index.jsonl)")
    return out


def parse_where(items) -> dict:
    """['alpha=10', 'method=pgsd'] -> {'alpha': 10, 'method': 'pgsd'} (values as TOML)."""
    out = {}
    for item in items or ():
        if "=" not in item:
            raise ValueError(f"--where: expected KEY=VALUE (e.g. method=pgsd), got {item!r}")
        key, text = item.split("=", 1)
        try:
            out[key.strip()] = tomllib.loads(f"v = {text}")["v"]
        except tomllib.TOMLDecodeError:
            out[key.strip()] = text
    return out


def select(items: list[Entry], where: dict) -> list[Entry]:
    """The entries whose keys equal every value of ``where`` (a list value: any of them)."""
    known = set().union(*(e.keys for e in items))
    for key in where:
        if key not in known:
            raise ValueError(f"--where: unknown key {key!r}; expected one of {sorted(known)}")

    def match(e, key, want):
        wants = want if isinstance(want, list) and not isinstance(e.keys.get(key), list) else [want]
        return any(canonical(e.keys.get(key)) == canonical(w) for w in wants)

    chosen = [e for e in items if all(match(e, k, v) for k, v in where.items())]
    if not chosen:
        raise ValueError(f"--where {where}: no finished cell matches")
    return chosen


def varying(items: list[Entry]) -> list[str]:
    """The keys whose values differ among ``items`` (in first-seen order)."""
    order = list(dict.fromkeys(k for e in items for k in e.keys))
    return [k for k in order if len({repr(canonical(e.keys.get(k))) for e in items}) > 1]


def label(entry: Entry, keys: list[str]) -> str:
    """'k=v ...' for ``keys``; a lone method is shown by its name."""
    if keys == ["method"]:
        return entry.method
    return " ".join(f"{k}={show(entry.keys.get(k))}" for k in keys) or entry.name


def final_costs(arrays: dict, method: str, config: dict) -> np.ndarray:
    """Per seed: mean one-step cost over the last pass (NaN for diverged seeds). (seeds,)"""
    cost, _ = stats.masked_cost(arrays, method)
    period = (config.get("env") or {}).get("period", min(config["steps"], 500))
    return cost[:, -min(int(period), cost.shape[1]) :].mean(axis=1)


TASK_KEYS = ("task", "Q", "R", "noise_std")
"""With every ``env.*`` key: what makes two cells the same task (system, noise and cost; the
learner's settings H, S, theta0, mask, alpha, ... do not)."""


def _is_task_key(key: str) -> bool:
    return key in TASK_KEYS or key.startswith("env.")


def task_id(entry: Entry) -> tuple:
    """The task of a cell: its values of TASK_KEYS and every ``env.*`` key."""
    return tuple((k, repr(canonical(v))) for k, v in sorted(entry.keys.items()) if _is_task_key(k))


def task_labels(items: list[Entry]) -> dict:
    """{task_id: label}: the task's name, plus the task keys that differ among the cells of that
    name ('linear noise_std=0.05')."""
    out = {}
    for name in dict.fromkeys(e.keys["task"] for e in items):
        same = [e for e in items if e.keys["task"] == name]
        keys = [k for k in varying(same) if _is_task_key(k)]
        for e in same:
            extra = " ".join(f"{k.removeprefix('env.')}={show(e.keys.get(k))}" for k in keys)
            out.setdefault(task_id(e), f"{name} {extra}".strip())
    return out


def _speed(cost, diverged, target: float) -> dict:
    """Steps to ``target`` (mean, lo, hi over the seeds reaching it; n/a count) and the mean
    cost over the run (mean, lo, hi) of one cell."""
    bin = min(BIN, cost.shape[1])  # a run shorter than a bin is one bin
    steps = stats.time_to_target(cost, target, bin) if np.isfinite(target) else cost[:, 0] * np.nan
    never = int(np.sum(np.isnan(steps) & ~diverged))
    reached = steps[~np.isnan(steps)]
    t_mean, t_lo, t_hi = stats.mean_ci(reached) if reached.size else (np.nan,) * 3
    a_mean, a_lo, a_hi = stats.mean_ci(stats.area_under_curve(cost))
    return {
        "target": float(target),
        "to_target": float(t_mean),
        "to_target_lo": float(t_lo),
        "to_target_hi": float(t_hi),
        "never": never,
        "auc": float(a_mean),
        "auc_lo": float(a_lo),
        "auc_hi": float(a_hi),
    }


def table_rows(root: str | Path, where: dict | None = None) -> list[dict]:
    """One row per finished cell: name, hash, task, seeds, final mean and CI, steps to the
    task's target (mean, CI, never: seeds that never stay below), mean cost over the run (auc,
    CI), diverged, wall time."""
    store = Store(root)
    items = select(entries(root), where or {})
    labels = task_labels(items)
    loaded = []
    for e in items:
        arrays, meta = store.load(e.hash)
        cost, diverged = stats.masked_cost(arrays, e.method)
        final = final_costs(arrays, e.method, meta["config"])
        loaded.append((e, meta, cost, diverged, stats.mean_ci(final)))
    finals: dict = {}
    for e, _, _, _, (mean, _, _) in loaded:  # learners set the target where a task has any
        if e.keys.get("alpha") is not None or all(
            o.keys.get("alpha") is None for o in items if task_id(o) == task_id(e)
        ):
            finals.setdefault(task_id(e), {})[e.hash] = mean
    targets = {  # NaN where every seed of every cell of the task diverged: no target
        t: stats.common_target(f, TARGET_FACTOR) if np.isfinite(list(f.values())).any() else np.nan
        for t, f in finals.items()
    }
    rows = []
    for e, meta, cost, diverged, (mean, lo, hi) in loaded:
        rows.append(
            {
                "cell": e.name,
                "hash": e.hash,
                "task": labels[task_id(e)],
                "seeds": meta["seeds"],
                "final": float(mean),
                "lo": float(lo),
                "hi": float(hi),
                **_speed(cost, diverged, targets[task_id(e)]),
                "diverged": meta["diverged"],
                "wall_s": meta["wall_s"],
            }
        )
    return rows


def _interval(mean, lo, hi, fmt="{:.3e}") -> tuple[str, str]:
    if not np.isfinite(mean):
        return "n/a", ""
    if not np.isfinite(lo):
        return fmt.format(mean), ""
    return fmt.format(mean), f"{fmt.format(lo)}..{fmt.format(hi)}"


def aligned(head: list[str], body: list[list[str]]) -> list[str]:
    widths = [max(len(x) for x in col) for col in zip(head, *body, strict=True)]
    lines = [
        "  ".join(x.ljust(w) for x, w in zip(row, widths, strict=True)) for row in [head] + body
    ]
    return [line.rstrip() for line in lines]


def table(root: str | Path, where: dict | None = None) -> str:
    """The summary table of a store as aligned text, with a caption stating each task's
    target."""
    rows = table_rows(root, where)
    head = [
        "cell", "task", "seeds", "final cost", "95% CI", "steps to target", "95% CI", "n/a",
        "cost over run", "95% CI", "diverged", "wall s", "hash",
    ]  # fmt: skip
    body = []
    for r in rows:
        live = r["seeds"] - r["diverged"]
        body.append(
            [
                r["cell"],
                r["task"],
                str(r["seeds"]),
                *_interval(r["final"], r["lo"], r["hi"]),
                *_interval(r["to_target"], r["to_target_lo"], r["to_target_hi"], "{:.0f}"),
                f"{r['never']}/{live}",
                *_interval(r["auc"], r["auc_lo"], r["auc_hi"]),
                f"{r['diverged']}/{r['seeds']}",
                f"{r['wall_s']:.1f}",
                r["hash"],
            ]
        )
    targets = ", ".join(
        f"{t}: {v:.3e}" for t, v in dict.fromkeys((r["task"], r["target"]) for r in rows)
    )
    caption = (
        "final cost: mean one-step cost over the last pass; steps to target: the step after which "
        f"every {BIN}-step bin's mean cost stays below the task's target, {TARGET_FACTOR:g} x the "
        f"lowest mean final cost among the task's learning cells shown ({targets}); n/a: seeds "
        "(not diverged) that never stay below it; cost over run: mean one-step cost over all steps "
        "(area under the curve / steps). Means with Student-t 95% CIs over the seeds that did not "
        "diverge."
    )
    return "\n".join([*aligned(head, body), "", *textwrap.wrap(caption, 100)])


# -- aggregate over tasks ------------------------------------------------------------------


def curve_panels(root: str | Path, by: list[str] | None = None, where: dict | None = None):
    """The learning curves of a store as arrays: {task: {"lines": {label: (cost (seeds, T),
    diverged (seeds,))}, "pd": the shared mean PD cost or None}}, one line per cell (labelled
    by the keys that vary among the panel's cells) or, with ``by``, one line per distinct value
    of those keys, pooling the seeds of the cells that share it."""
    store = Store(root)
    items = select(entries(root), where or {})
    if by:
        known = set().union(*(e.keys for e in items))
        for key in by:
            if key not in known:
                raise ValueError(f"--by: unknown key {key!r}; expected one of {sorted(known)}")
    panels = {}
    for task in dict.fromkeys(e.keys["task"] for e in items):
        panel = [e for e in items if e.keys["task"] == task]
        keys = by or varying(panel) or ["method"]
        groups: dict[str, list] = {}
        pd = set()
        for e in panel:
            arrays, _ = store.load(e.hash)
            groups.setdefault(label(e, keys), []).append(arrays | {"method": e.method})
            if "pd_eval_cost" in arrays:
                pd.add(float(np.mean(arrays["pd_eval_cost"])))
        lines = {}
        for name, group in groups.items():
            steps = {g[f"{g['method']}_cost"].shape[1] for g in group}
            if len(steps) > 1:
                raise ValueError(
                    f"--by {by}: line '{name}' pools cells of different lengths {sorted(steps)}; "
                    "add the key that differs to --by or --where"
                )
            cost = np.concatenate([g[f"{g['method']}_cost"] for g in group])
            diverged = np.concatenate([g[f"{g['method']}_diverged"] for g in group])
            suffix = f", {len(group)} cells" if len(group) > 1 else ""
            lines[name + suffix] = (cost, diverged)
        panels[task] = {"lines": lines, "pd": pd.pop() if len(pd) == 1 else None}
    return panels


def curves(root, out, by=None, where=None, bin: int = 20, title: str = "") -> Path:
    """Learning curves of a store (:func:`curve_panels`) drawn to ``out``; returns the path."""
    fig = sweep_plot.curves_figure(curve_panels(root, by, where), bin, title)
    return sweep_plot.save(fig, out)


def figure(root: str | Path, spec: dict, out_dir: str | Path) -> tuple[Path | None, list[str]]:
    """Draw one [[figure]] of a sweep file from its store: (path or None, methods missing).

    spec: name (file stem), kind ('curves' or 'trajectory'), methods (the figure's lines, in
    order; those without a finished cell are reported missing, e.g. not yet implemented),
    title, and where (extra key filters). A trajectory figure shows seed 0's evaluation pass
    of the PD controller and of each method's learned controller against the desired path."""

    name, kind = spec.get("name"), spec.get("kind", "curves")
    if not name or kind not in ("curves", "trajectory"):
        raise ValueError(f"figure: expected name and kind 'curves' or 'trajectory', got {spec}")
    methods = list(spec.get("methods", []))
    items = select(entries(root), spec.get("where", {}))
    present = [m for m in methods if any(e.method == m for e in items)] if methods else None
    missing = [m for m in methods if m not in (present or [])]
    if present == []:
        return None, missing
    if present:
        items = [e for e in items if e.method in present]
    out = Path(out_dir) / f"{name}.png"
    if kind == "curves":
        where = {**spec.get("where", {}), **({"method": present} if present else {})}
        return curves(root, out, by=["method"], where=where, title=spec.get("title", "")), missing
    store = Store(root)
    results: dict = {}
    for m in dict.fromkeys(e.method for e in items):
        cells = [e for e in items if e.method == m]
        if len(cells) > 1:
            names = [e.name for e in cells]
            raise ValueError(f"figure {name}: {len(cells)} cells of method {m} {names}; add where")
        arrays, _ = store.load(cells[0].hash)
        if f"{m}_eval_xy" not in arrays:
            raise ValueError(f"figure {name}: cell '{cells[0].name}' has no evaluation pass")
        results.update(arrays)
    fig = plot.trajectory_figure(results, present or [e.method for e in items])
    if fig is None:
        raise ValueError(f"figure {name}: the task has no positions to draw")
    if spec.get("title"):
        fig.suptitle(spec["title"])
        fig.tight_layout()
    return sweep_plot.save(fig, out), missing

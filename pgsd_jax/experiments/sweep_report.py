"""Reading a sweep's store back: summary tables and learning-curve figures (nothing recomputed).

Every finished cell (pgsd_jax.experiments.store) is an :class:`Entry`. Its *keys* are the sweep's
axes as
named there (``method``, ``alpha``, ``H``, ...) plus a flat view of its config: ``task``,
``seeds``, ``steps``, ``seed``, ``method``, ``alpha``, ``optimizer``, the method's options by
name, the [problem] overrides by name (``H``, ``S``, ...) and ``env.FIELD``. Plots and tables
select cells by these keys (``--where alpha=10``) and label or pool lines by them (``--by``).

Final cost of a seed: its mean one-step cost over the last P steps, P = one pass of the task's
path (the env's ``period``, else min(steps, 500)), as ``pgsd run`` reports it; the table gives
the mean over non-diverged seeds and its t-based 95% CI (pgsd_jax.stats).
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from pgsd_jax import stats
from pgsd_jax.experiments.store import Store, canonical
from pgsd_jax.experiments.sweep import show
from pgsd_jax.plotting import curves as plot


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
    out.update(settings.get("options", {}))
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
    cost = np.array(arrays[f"{method}_cost"], np.float64)
    cost[np.asarray(arrays[f"{method}_diverged"], bool)] = np.nan
    period = (config.get("env") or {}).get("period", min(config["steps"], 500))
    return cost[:, -min(int(period), cost.shape[1]) :].mean(axis=1)


def table_rows(root: str | Path, where: dict | None = None) -> list[dict]:
    """One row per finished cell: name, hash, seeds, final mean and CI, diverged, wall time."""
    store = Store(root)
    rows = []
    for e in select(entries(root), where or {}):
        arrays, meta = store.load(e.hash)
        mean, lo, hi = stats.mean_ci(final_costs(arrays, e.method, meta["config"]))
        rows.append(
            {
                "cell": e.name,
                "hash": e.hash,
                "task": e.keys["task"],
                "seeds": meta["seeds"],
                "final": float(mean),
                "lo": float(lo),
                "hi": float(hi),
                "diverged": meta["diverged"],
                "wall_s": meta["wall_s"],
            }
        )
    return rows


def table(root: str | Path, where: dict | None = None) -> str:
    """The summary table of a store as aligned text."""
    rows = table_rows(root, where)
    head = ["cell", "task", "seeds", "final cost", "95% CI", "diverged", "wall s", "hash"]
    body = [
        [
            r["cell"],
            r["task"],
            str(r["seeds"]),
            f"{r['final']:.3e}",
            f"{r['lo']:.3e}..{r['hi']:.3e}",
            f"{r['diverged']}/{r['seeds']}",
            f"{r['wall_s']:.1f}",
            r["hash"],
        ]
        for r in rows
    ]
    widths = [max(len(x) for x in col) for col in zip(head, *body, strict=True)]
    lines = [
        "  ".join(x.ljust(w) for x, w in zip(row, widths, strict=True)) for row in [head] + body
    ]
    return "\n".join(line.rstrip() for line in lines)


def curves(
    root: str | Path,
    out: str | Path,
    by: list[str] | None = None,
    where: dict | None = None,
    bin: int = 20,
    title: str = "",
) -> Path:
    """Learning curves of a store: one panel per task, one line per cell (labelled by the keys
    that vary among the panel's cells) or, with ``by``, one line per distinct value of those
    keys, pooling the seeds of the cells that share it. Returns the written path."""

    store = Store(root)
    items = select(entries(root), where or {})
    if by:
        known = set().union(*(e.keys for e in items))
        for key in by:
            if key not in known:
                raise ValueError(f"--by: unknown key {key!r}; expected one of {sorted(known)}")
    tasks = list(dict.fromkeys(e.keys["task"] for e in items))
    fig, axes = plt.subplots(1, len(tasks), figsize=(7 * len(tasks), 4.5), squeeze=False)
    for ax, task in zip(axes[0], tasks, strict=True):
        panel = [e for e in items if e.keys["task"] == task]
        keys = by or varying(panel) or ["method"]
        lines: dict[str, list] = {}
        pd = set()
        for e in panel:
            arrays, _ = store.load(e.hash)
            lines.setdefault(label(e, keys), []).append(arrays | {"method": e.method})
            if "pd_eval_cost" in arrays:
                pd.add(float(np.mean(arrays["pd_eval_cost"])))
        for name, group in lines.items():
            steps = {g[f"{g['method']}_cost"].shape[1] for g in group}
            if len(steps) > 1:
                raise ValueError(
                    f"--by {by}: line '{name}' pools cells of different lengths {sorted(steps)}; "
                    "add the key that differs to --by or --where"
                )
            cost = np.concatenate([g[f"{g['method']}_cost"] for g in group])
            diverged = np.concatenate([g[f"{g['method']}_diverged"] for g in group])
            suffix = f", {len(group)} cells" if len(group) > 1 else ""
            plot.band(ax, cost, diverged, name + suffix, bin)
        if len(pd) == 1:  # one PD baseline shared by every cell of the panel
            ax.axhline(pd.pop(), color="gray", ls="--", lw=1, label="initial PD")
        plot.cost_axes(ax, bin)
        ax.set_title(title or f"{task}: average cost, 95% CI over seeds")
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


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
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out, missing

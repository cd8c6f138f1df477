"""Sweeps: a base experiment config and axes to vary, expanded into cells, run into a store.

A sweep file (``configs/sweeps/*.toml``)::

    base = "../arm.toml"      # an experiment config, relative to this file (or a [base] table)
    [set]                     # optional overrides of the base, as --set would: "problem.H" = 10
    [axes]                    # every combination of these values is a cell
    method = ["pgsd", "exact"]
    seeds = [20]
    [labels]                  # optional names of an axis's values, in order (for S variants)
    S = ["own joint", "crossed"]
    [[grid]]                  # optional: several grids, each crossed with [axes]; the cells are
    method = ["pgsd"]         # their union (e.g. a step-size grid per method)
    alpha = [5.0, 10.0]
    [sweep]                   # options: evaluate (true), full (false), tune (false: true tunes
                              # each cell's step size first); see SweepOptions
    [[figure]]                # optional figures for scripts/reproduce_paper.py
    (pgsd_jax.plotting.paper)

Axis names: ``method``; ``task``, ``seeds``, ``steps``, ``seed``; ``alpha``, ``optimizer`` and any
estimator option (e.g. ``sigma``), all of the cell's method; a [problem] field (``H``, ``S``,
``Q``, ``R``, ``theta0``, ``mask``, ``noise_std``, ``diverge_cost``); or a dotted key under
``env.``, ``problem.``, ``policy.`` (``policy.kind``, ``policy.hidden``) or
``method.NAME.``. A cell runs one method (without a method axis, the
base's methods are one), so its resolved config holds only that method's settings; its store
hash is the hash of that config (pgsd_jax.experiments.sweeps.store). Two cells with one resolved
config
are an
error, as are unknown axes and empty ones.

Running a sweep: :mod:`pgsd_jax.experiments.sweeps.run`.
"""

from __future__ import annotations

import copy
import dataclasses
import inspect
import itertools
import json
from dataclasses import dataclass, field
from pathlib import Path

from pgsd_jax import estimators, files
from pgsd_jax.experiments import config
from pgsd_jax.experiments.config import ExperimentConfig, ProblemConfig
from pgsd_jax.experiments.sweeps.store import config_hash

TOP_AXES = ("task", "seeds", "steps", "seed")
METHOD_AXES = ("alpha", "optimizer")
PROBLEM_AXES = tuple(f.name for f in dataclasses.fields(ProblemConfig))
SECTIONS = ("base", "set", "axes", "labels", "grid", "sweep", "figure")


@dataclass(frozen=True)
class SweepOptions:
    """The [sweep] table."""

    evaluate: bool = True
    """Also store the evaluation runs (initial PD and learned controller, one pass each), which
    the trajectory figures and the PD line of the curves need."""
    full: bool = False
    """Also store the per-update parameters (theta_hist) and per-step positions of every seed
    (large: 1000 seeds x 2000 steps is tens of MB per cell)."""
    tune: bool = False
    """Tune each learning cell's step size before it runs, by ``pgsd tune``'s procedure with its
    defaults (pgsd_jax.experiments.procedures.tune: tune_seeds seeds from root seed seed + 1000,
    step sizes
    the cell's alpha * 2^j, j = -3..3, extended at an edge, the edge of stability located,
    rule 'region' with margin 1, refined in quarter octaves, validated on 20 fresh seeds), so
    every cell of a comparison gets the same procedure; the cell then runs with the chosen step
    size, and its record holds the choice, its validation and the tuning cost (``tune``; its
    config keeps the starting alpha, so the cell's identity does not depend on the outcome;
    tables and plots show the tuned alpha)."""
    tune_seeds: int = 5
    """Tuning seeds per cell when ``tune`` is on."""

    def __post_init__(self):
        if isinstance(self.tune_seeds, bool) or not isinstance(self.tune_seeds, int):
            raise ValueError(
                f"sweep.tune_seeds: expected a positive integer, got {self.tune_seeds!r}"
            )
        if self.tune_seeds < 1:
            raise ValueError(
                f"sweep.tune_seeds: expected a positive integer, got {self.tune_seeds}"
            )

    def identity(self) -> dict:
        """What the options add to a cell's identity (its store hash and the record of which
        arrays it holds): evaluate and full, and the tuning settings when ``tune`` is on (so
        stores written before ``tune`` existed keep their hashes)."""
        out = {"evaluate": self.evaluate, "full": self.full}
        if self.tune:
            out.update(tune=True, tune_seeds=self.tune_seeds)
        return out


@dataclass(frozen=True)
class Cell:
    """One point of the grid: a one-method config, its store hash, a name for people."""

    config: ExperimentConfig
    hash: str
    name: str
    """``axis=value`` for each axis of its grid, e.g. 'method=pgsd alpha=10'."""
    axes: dict = field(compare=False)
    """axis -> value as shown (its label where [labels] names it)."""

    @property
    def method(self) -> str:
        return self.config.methods[0]


@dataclass(frozen=True)
class Sweep:
    cells: tuple[Cell, ...]
    options: SweepOptions = SweepOptions()
    figures: tuple = ()
    """The raw [[figure]] tables (see pgsd_jax.experiments.sweeps.table.figure)."""


def option_names() -> set[str]:
    """Every option name any registered estimator takes (e.g. sigma)."""
    return {
        p for f in estimators.registry._registry().values() for p in inspect.signature(f).parameters
    }


def target(axis: str, method: str) -> tuple[str, ...]:
    """The config path an axis sets for a cell of ``method``; ValueError for unknown axes."""
    if axis in TOP_AXES:
        return (axis,)
    if axis in METHOD_AXES or axis in option_names():
        return ("method", method, axis)
    if axis in PROBLEM_AXES:
        return ("problem", axis)
    head, _, rest = axis.partition(".")
    if rest and head in ("env", "problem", "method", "policy"):
        return tuple(axis.split("."))
    known = sorted({"method", *TOP_AXES, *METHOD_AXES, *PROBLEM_AXES, *option_names()})
    raise ValueError(
        f"axes: unknown axis {axis!r}; expected one of {known} or a dotted key under env., "
        "problem., policy. or method.NAME. (e.g. env.noise_std, method.pgsd.alpha, policy.kind)"
    )


def _flatten(table: dict, where: str, prefix: str = "") -> dict[str, list]:
    """Nested TOML tables of axes -> {'a.b': [values]}, each a non-empty list."""
    out = {}
    for key, value in table.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(_flatten(value, where, f"{name}."))
        elif not isinstance(value, list):
            raise ValueError(
                f"{where}.{name}: expected a list of values (e.g. [{value!r}]), got {value!r}"
            )
        elif not value:
            raise ValueError(f"{where}.{name}: expected a non-empty list of values, got []")
        else:
            out[name] = value
    return out


def _set_path(raw: dict, path: tuple[str, ...], value) -> None:
    node = raw
    for part in path[:-1]:
        node = node.setdefault(part, {})
        if not isinstance(node, dict):
            raise ValueError(f"{'.'.join(path)}: {part!r} is not a table")
    node[path[-1]] = copy.deepcopy(value)


def show(value) -> str:
    """A value as a cell's name shows it: numbers short, a file path by its file name, a table
    or list as JSON cut at 28 characters."""
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, str) and "/" in value and Path(value).suffix:
        return Path(value).name
    if isinstance(value, str | int):
        return str(value)
    text = json.dumps(value, separators=(",", ":"))
    return text if len(text) <= 28 else text[:25] + "..."


def load(path: str | Path, overrides: tuple[str, ...] = ()) -> Sweep:
    """Load a sweep TOML and expand it into cells; ``overrides`` (KEY=VALUE) apply to the base."""
    path = Path(path)
    return from_dict(config.load_raw(path), path.parent, overrides)


def from_dict(raw: dict, base_dir: str | Path = ".", overrides: tuple[str, ...] = ()) -> Sweep:
    """A :class:`Sweep` from the parsed sweep TOML (relative base paths from ``base_dir``)."""
    unknown = sorted(set(raw) - set(SECTIONS))
    if unknown:
        raise ValueError(f"sweep: unknown key(s) {unknown}; expected some of {list(SECTIONS)}")
    base = raw.get("base", {})
    if isinstance(base, str):  # file fields relative to the base config's folder
        file = Path(base_dir) / base
        base = config.anchor_paths(config.load_raw(file), file.resolve().parent)
    elif isinstance(base, dict):  # ... or to the sweep file's, for an inline [base]
        base = config.anchor_paths(base, Path(base_dir).resolve())
    else:
        raise ValueError(f"base: expected a config path or a [base] table, got {base!r}")
    base = copy.deepcopy(base)
    for key, value in _flatten_set(raw.get("set", {})).items():
        _set_path(base, tuple(key.split(".")), value)
    for item in overrides:
        config.set_override(base, item)
    common = _flatten(raw.get("axes", {}), "axes")
    grid_tables = raw.get("grid", [{}])
    if not isinstance(grid_tables, list) or not all(isinstance(g, dict) for g in grid_tables):
        raise ValueError("grid: expected [[grid]] tables of axes")
    if not grid_tables:
        raise ValueError("grid: expected at least one [[grid]] table, got none (no cells)")
    grids = []
    for i, table in enumerate(grid_tables):
        grid = _flatten(table, f"grid[{i}]")
        both = sorted(set(grid) & set(common))
        if both:
            raise ValueError(f"grid[{i}]: axis {both} is also in [axes]; keep it in one place")
        grids.append({**common, **grid})
    for grid in grids:
        for axis in grid:
            if axis != "method":
                target(axis, "m")
        for axis, values in grid.items():  # file fields as axes: relative to the sweep's folder
            if axis.startswith("env."):
                key, folder = axis[4:], Path(base_dir).resolve()
                one = [
                    config.anchor_paths({**base, "env": {key: v}}, folder, [key]) for v in values
                ]
                grid[axis] = [raw_one["env"][key] for raw_one in one]
            parts = axis.split(".")
            if len(parts) == 3 and parts[0] == "method" and parts[1] in estimators.names():
                if parts[2] in getattr(estimators.factory(parts[1]), "PATH_OPTIONS", ()):
                    folder = Path(base_dir).resolve()  # e.g. method.model.xml
                    grid[axis] = [files.anchored(v, folder) for v in values]
    labels = _flatten(raw.get("labels", {}), "labels")
    for axis, names in labels.items():
        sizes = {len(g[axis]) for g in grids if axis in g}
        if not sizes:
            raise ValueError(f"labels.{axis}: no axis {axis!r} to label")
        if sizes != {len(names)}:
            raise ValueError(
                f"labels.{axis}: expected one label per value ({sorted(sizes)}), got {len(names)}"
            )
    opts = raw.get("sweep", {})
    bad = sorted(set(opts) - {f.name for f in dataclasses.fields(SweepOptions)})
    if bad:
        names = [f.name for f in dataclasses.fields(SweepOptions)]
        raise ValueError(f"sweep: unknown option(s) {bad}; expected some of {names}")
    for key, value in opts.items():
        if key != "tune_seeds" and not isinstance(value, bool):
            raise ValueError(f"sweep.{key}: expected true or false, got {value!r}")
    figures = raw.get("figure", [])
    if not isinstance(figures, list) or not all(isinstance(f, dict) for f in figures):
        raise ValueError("figure: expected [[figure]] tables")
    options = SweepOptions(**opts)
    cells = expand(base, grids, labels, options)
    return Sweep(tuple(cells), options, tuple(figures))


def _flatten_set(table: dict, prefix: str = "") -> dict:
    out = {}
    for key, value in table.items():
        if isinstance(value, dict):
            out.update(_flatten_set(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def expand(
    base: dict,
    grids: list[dict[str, list]],
    labels: dict | None = None,
    options: SweepOptions = SweepOptions(),
) -> list[Cell]:
    """Every combination of every grid's axes applied to the raw base config, as cells.

    Order: grids in order; within one, the product of the [axes] then the grid's own axes, in
    the order written (the last varies fastest). A grid without a method axis gets the base's
    methods as its first axis."""
    labels = labels or {}
    cells: list[Cell] = []
    seen: dict[str, Cell] = {}
    for grid in grids:
        if "method" not in grid:
            grid = {"method": list(base.get("methods", ExperimentConfig.methods)), **grid}
        names = list(grid)
        for combo in itertools.product(*(range(len(grid[a])) for a in names)):
            values = {a: grid[a][i] for a, i in zip(names, combo, strict=True)}
            shown = {
                a: labels[a][i] if a in labels else values[a]
                for a, i in zip(names, combo, strict=True)
            }
            name = " ".join(f"{a}={show(v)}" for a, v in shown.items())
            method = values["method"]
            if not isinstance(method, str):
                raise ValueError(f"axes.method: expected estimator names, got {method!r}")
            raw = copy.deepcopy(base)
            raw["methods"] = [method]
            for axis in names:
                if axis != "method":
                    _set_path(raw, target(axis, method), values[axis])
            try:
                cfg = config.from_dict(raw)
            except ValueError as err:
                raise ValueError(f"cell '{name}': {err}") from None
            cfg = dataclasses.replace(cfg, method={method: cfg.method[method]})
            h = config_hash(cfg.to_dict(), options.identity())
            if h in seen:
                raise ValueError(
                    f"sweep: cells '{seen[h].name}' and '{name}' have the same resolved config "
                    f"(hash {h}); an axis value is repeated or an axis does not apply to the "
                    "cell's method (put such axes in a [[grid]] of that method)"
                )
            cell = Cell(cfg, h, name, {a: _plain(v) for a, v in shown.items()})
            seen[h] = cell
            cells.append(cell)
    return cells


def _plain(value):
    return json.loads(json.dumps(value))


# -- running ----------------------------------------------------------------------------------

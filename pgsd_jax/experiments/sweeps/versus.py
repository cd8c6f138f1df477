"""Final cost and steps to target against a numeric key of a sweep's cells (a model-error sweep).

    pgsd plot STORE --x scale.body_mass [--where K=V] [--by KEYS] [--reference method=pgsd]

The cells that have the key ``x`` (e.g. the model estimator at several mass errors) make lines:
final cost (mean and 95% CI over seeds, as ``pgsd table`` computes it) against x, one line per
value of the ``--by`` keys it has (default: the method). The cells without it (PGSD, the exact
gradient, a linearised model) are flat references named by their grid's axes, except those with
a sibling key (for x = ``scale.body_mass``, a cell with ``scale.geom_friction`` but no mass
factor): they belong to another part of the sweep and are left out. Against each
*reference* (the cells matching ``--reference``, default ``method=pgsd``) every line's
crossings are reported: the values of x where the line's mean final cost crosses the
reference's, interpolated linearly in log x between the two neighbouring points, and the points
where the reference is lower with the two 95% intervals apart (``lo`` of the line above ``hi``
of the reference).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pgsd_jax.experiments.provenance import canonical
from pgsd_jax.experiments.sweeps import table
from pgsd_jax.experiments.sweeps.spec import show
from pgsd_jax.plotting import versus as versus_plot


def crossings(xs, ys, ref: float) -> list[float]:
    """The x where ys - ref changes sign between neighbours (linear in log x); xs sorted, > 0."""
    xs, d = np.asarray(xs, np.float64), np.asarray(ys, np.float64) - ref
    out = []
    for i in range(len(xs) - 1):
        a, b = d[i], d[i + 1]
        if np.isfinite(a) and np.isfinite(b) and a * b < 0:
            la, lb = np.log(xs[i]), np.log(xs[i + 1])
            out.append(float(np.exp(la + (lb - la) * a / (a - b))))
    return out


def _label(entry, by) -> str:
    """A line's name: its values of the ``by`` keys it has (default: its method)."""
    keys = [k for k in by or ["method"] if entry.keys.get(k) is not None]
    return table.label(entry, keys)


def versus(root, x: str, where=None, by=None, reference=None) -> dict:
    """The data of the figure: {"x", "lines": {label: [(x, row), ...] sorted}, "references":
    {label: row}, "comparisons": [...]} with rows of :func:`table.table_rows`.

    ValueError if no cell has ``x``, a value of ``x`` is not a positive number, or no cell
    matches ``reference``."""
    rows = table.table_rows(root, where)
    keyed = {e.hash: e for e in table.entries(root)}
    lines: dict = {}
    refs: dict = {}
    ref_where = table.parse_where(reference or ["method=pgsd"])
    chosen = set()
    head = x.rsplit(".", 1)[0] + "." if "." in x else None
    for row in rows:
        e = keyed[row["hash"]]
        value = e.keys.get(x)
        if value is None and head and any(k.startswith(head) for k in e.keys):
            continue  # a cell of another part of the sweep (another scaled field): left out
        if value is None:
            axes = e.record.get("axes") or {}  # its grid's axes: 'method=pgsd S=hand'
            label = " ".join(f"{k}={show(v)}" for k, v in axes.items()) or e.name
            refs[label] = row
            if all(canonical(e.keys.get(k)) == canonical(v) for k, v in ref_where.items()):
                chosen.add(label)
            continue
        if isinstance(value, bool) or not isinstance(value, int | float) or value <= 0:
            raise ValueError(f"--x {x}: expected positive numbers, cell {e.name!r} has {value!r}")
        lines.setdefault(_label(e, by), []).append((float(value), row))
    if not lines:
        known = sorted(set().union(*(e.keys for e in keyed.values())))
        raise ValueError(f"--x {x}: no finished cell has this key; expected one of {known}")
    if not chosen:
        raise ValueError(f"--reference {reference or ['method=pgsd']}: no reference cell matches")
    comparisons = []
    for name, points in lines.items():
        points.sort(key=lambda p: p[0])
        xs = [p[0] for p in points]
        for ref_name in sorted(chosen):
            ref = refs[ref_name]
            worse = [p[0] for p in points if p[1]["lo"] > ref["hi"]]
            comparisons.append(
                {
                    "line": name,
                    "reference": ref_name,
                    "crossings": crossings(xs, [p[1]["final"] for p in points], ref["final"]),
                    "reference_lower": [p[0] for p in points if p[1]["final"] > ref["final"]],
                    "reference_lower_ci_apart": worse,
                    "range": (xs[0], xs[-1]),
                }
            )
    return {"x": x, "lines": lines, "references": refs, "comparisons": comparisons}


def text(data: dict) -> str:
    """The figure's numbers as text: one row per point and reference, then the crossings."""
    out = [f"final cost (mean, 95% CI) and steps to target against {data['x']}"]
    for name, points in data["lines"].items():
        for value, row in points:
            out.append(f"  {name:<28} {data['x']}={value:<8g} {_row(row)}")
    for name, row in data["references"].items():
        out.append(f"  {name:<28} {'(reference)':<{len(data['x']) + 9}} {_row(row)}")
    for c in data["comparisons"]:
        lo, hi = c["range"]
        cross = ", ".join(f"{v:.3g}" for v in c["crossings"]) or f"none in [{lo:g}, {hi:g}]"
        where = ", ".join(f"{v:g}" for v in c["reference_lower"]) or "nowhere"
        apart = ", ".join(f"{v:g}" for v in c["reference_lower_ci_apart"]) or "nowhere"
        out.append(
            f"{c['line']} vs {c['reference']}: crossings at {data['x']} = {cross}; the reference "
            f"is lower at {where} (95% CIs apart at {apart})"
        )
    return "\n".join(out)


def _row(row: dict) -> str:
    final = f"{row['final']:.4g} [{row['lo']:.4g}, {row['hi']:.4g}]"
    steps = "n/a" if not np.isfinite(row["to_target"]) else f"{row['to_target']:.0f}"
    return f"final {final}  to target {steps} (never {row['never']})  diverged {row['diverged']}"


def figure(root, x: str, out: str | Path, where=None, by=None, reference=None):
    """Write the figure (final cost and steps to target against x); returns (path, data)."""
    data = versus(root, x, where, by, reference)
    return versus_plot.plot(data, out), data

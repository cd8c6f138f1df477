"""What ``pgsd tune`` leaves behind: the choice written into a config's ``[method.NAME]`` table
with the comment that says how it was chosen, and a ``tune.json`` grid read back as the curve of
the step-size figure (:func:`grid_curve`) and the ranking across step sizes (:func:`ranking`).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from pgsd_jax import files, stats

COMMENT = "# tune: "
"""The prefix of the comment lines ``--write`` puts above a method's table."""
FINAL_FRACTION = 0.1
"""A seed's final cost: its mean one-step cost over the last tenth of the run."""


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


def grid_curve(record: dict) -> dict:
    """A tune.json record (``pgsd tune --out``) as the curve of the step-size figure, for the
    option setting the choice was made in: {"method", "alpha": (A,), "final": (A, 3) [mean,
    lo, hi] of the tuning seeds' final costs (the last FINAL_FRACTION of the run; diverged seeds
    left out), "stable": (A,) bool (no tuning seed unstable), "chosen": the chosen alpha,
    "reference": [mean, lo, hi] without learning (alpha = 0)}, alphas ascending. [lo, hi] is
    the 95% percentile bootstrap interval of the mean (:func:`pgsd_jax.stats.bootstrap_ci`):
    it stays inside the seeds' range, so on the figure's log axis it stays positive where a
    Student t interval's lower edge went below 0 (drawn as bars to the bottom of the plot)."""
    setting = next(
        (s for s in record["cells"] if s["options"] == record["options"]), record["cells"][0]
    )
    cells = sorted(setting["cells"], key=lambda c: c["alpha"])

    def ci(values):
        mean, lo, hi = stats.bootstrap_ci([np.nan if v is None else v for v in values])
        return [None if not np.isfinite(v) else float(v) for v in (mean, lo, hi)]

    return {
        "method": record["method"],
        "alpha": [c["alpha"] for c in cells],
        "final": [ci(c["final"]) for c in cells],
        "stable": [not any(c["unstable"]) for c in cells],
        "chosen": record["alpha"],
        "reference": ci(setting["reference"]["final"]),
    }


def ranking(curves: list[dict]) -> dict:
    """Does the ranking of the methods at their chosen step sizes hold over their whole stable
    ranges? Per method: its final cost at the chosen step (mean of the tuning seeds) and the
    best and worst mean over its stable step sizes. The order at the chosen points holds
    everywhere when, for each method and the next-better one, the worse method's best stable
    mean is above the better method's worst stable mean. Returns {"order": [methods, best
    first], "best_order": the methods by their best stable mean, "same_at_best": whether the
    two orders agree, "chosen": {method: mean}, "stable_range": {method: [best, worst]},
    "holds": {"A<B": bool, ...} for consecutive pairs, "holds_all": bool}."""
    chosen, ranges = {}, {}
    for c in curves:
        means = np.array([f[0] for f in c["final"]], float)
        stable = np.asarray(c["stable"], bool) & np.isfinite(means)
        at = int(np.argmin(np.abs(np.asarray(c["alpha"]) - c["chosen"])))
        chosen[c["method"]] = float(means[at])
        ranges[c["method"]] = [float(means[stable].min()), float(means[stable].max())]
    order = sorted(chosen, key=chosen.get)
    holds = {
        f"{better}<{worse}": ranges[worse][0] > ranges[better][1]
        for better, worse in zip(order, order[1:], strict=False)
    }
    best_order = sorted(ranges, key=lambda m: ranges[m][0])
    return {
        "order": order,
        "best_order": best_order,
        "same_at_best": best_order == order,
        "chosen": chosen,
        "stable_range": ranges,
        "holds": holds,
        "holds_all": all(holds.values()),
    }

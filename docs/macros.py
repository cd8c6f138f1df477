"""mkdocs-macros for the pages: the records under docs/results/ as ``rec``, and formatters.

    {{ rec.arm_run.methods.pgsd.final | ci }}          "7.97e-05 [7.61e-05, 8.33e-05]"
    {{ rec.arm_run.methods.pgsd.final[0] | num }}      "7.97e-05"
    {{ rec.quadruped_run.methods.pgsd.first_climb | ci(".1f") }}
    {{ command("arm_run") }}                           the command that wrote the record
    {{ pending("car_run", "car") }}                    the line shown while a record is missing
    {{ table("tune_arm_pgsd") }}                       a record's "table" (head + rows) as Markdown
    {{ ranking("arm_step_sizes") }}                    the order across step sizes, in words
    {{ tuned("tune_arm_pgsd", "pgsd") }}               a list item: what a tune ran, cost, chose
    {{ cfg.quadruped.env.t_jump }}                     a setting of configs/quadruped.toml (its
                                                       defaults included), as the code loads it
    {{ sweep.mjcf_defaults.base.method.pgsd.alpha }}   a setting of configs/sweeps/NAME.toml, as
                                                       written in the file
    {{ default.mjcf.amplitude_fraction }}              an [env] field's default (the task's
                                                       Config), for a page that states it
    {{ ran.quadruped_before.env.t_jump }}              the config a record's command ran with

Every number a page shows comes from here (tests/test_records.py checks that no other measured
number is typed into a page); ``scripts/docs_records.py`` regenerates the records.
"""

from __future__ import annotations

import dataclasses
import json
import tomllib
from pathlib import Path

from pgsd_jax import envs
from pgsd_jax.experiments import config

RESULTS = Path(__file__).resolve().parent / "results"
CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def _records() -> dict:
    out = {}
    for path in sorted(RESULTS.glob("*.json")):
        record = json.loads(path.read_text())
        out[path.stem] = record
    return out


def _configs() -> dict:
    """configs/NAME.toml as loaded by the code (every default filled in), by NAME."""
    return {path.stem: config.load(path).to_dict() for path in sorted(CONFIGS.glob("*.toml"))}


def _sweeps() -> dict:
    """configs/sweeps/NAME.toml as written (a sweep file has no defaults to fill), by NAME."""
    paths = sorted((CONFIGS / "sweeps").glob("*.toml"))
    return {path.stem: tomllib.loads(path.read_text()) for path in paths}


def _defaults() -> dict:
    """Each registered task's [env] defaults (its Config's fields that have one), by task."""
    out = {}
    for name in envs.names():
        fields = dataclasses.fields(envs.load(name).Config)
        out[name] = {f.name: f.default for f in fields if f.default is not dataclasses.MISSING}
    return out


def num(x, fmt: str = ".3g") -> str:
    """A number in ``fmt`` ("n/a" for None: a NaN in the record)."""
    if x is None:
        return "n/a"
    if isinstance(x, int) and fmt == ".3g":
        return f"{x:,}" if abs(x) >= 10000 else str(x)
    return format(x, fmt)


def ci(triple, fmt: str = ".3g") -> str:
    """[mean, lo, hi] as "mean [lo, hi]" (the 95% CI over seeds)."""
    mean, lo, hi = triple
    if lo is None or hi is None:
        return num(mean, fmt)
    return f"{num(mean, fmt)} [{num(lo, fmt)}, {num(hi, fmt)}]"


def pct(x, fmt: str = ".1f") -> str:
    """A fraction as a percentage."""
    return "n/a" if x is None else f"{format(100 * x, fmt)}%"


RECORD_VARIABLES = ("rec", "ran")
"""The page variables keyed by record name (tests/test_records.py reads them as reads)."""
RECORD_MACROS = ("command", "pending", "provenance", "table", "ranking", "tuned")
"""The macros whose first argument is a record's name (likewise)."""


def define_env(env):
    records = _records()
    env.variables["rec"] = {k: v["values"] for k, v in records.items()}
    env.variables["cfg"] = _configs()
    env.variables["sweep"] = _sweeps()
    env.variables["default"] = _defaults()
    env.variables["ran"] = {k: v["provenance"].get("config") for k, v in records.items()}
    env.filter(num)
    env.filter(ci)
    env.filter(pct)

    @env.macro
    def command(name: str) -> str:
        """The command line that wrote record ``name``, as inline code."""
        return f"`{records[name]['provenance']['command']}`"

    @env.macro
    def pending(name: str, job: str) -> str:
        """The line a page shows where record ``name`` is not in the checkout yet."""
        return (
            f"*Record `{name}` is not in this checkout yet: `python scripts/docs_records.py "
            f"--only {job}` measures it and writes it.*"
        )

    @env.macro
    def provenance(name: str) -> str:
        """One line: the command, commit, date and machine of record ``name``."""
        p = records[name]["provenance"]
        m = p.get("machine", {})
        return (
            f"`{p['command']}` (commit {p['git_commit'][:10]}, {p['date'][:10]}, "
            f"{m.get('cores', '?')} cores, jax {p['versions'].get('jax')}, "
            f"mujoco {p['versions'].get('mujoco')})"
        )

    @env.macro
    def ranking(name: str) -> str:
        """What a step-size record (``tune_record.ranking``) says of the order across step
        sizes: per pair of neighbours in the order at the chosen steps, whether every stable
        step of the better one beats every stable step of the other; then the order at each
        method's best stable step."""
        r = records[name]["values"]
        order = r["order"]
        pairs = []
        for better, worse in zip(order, order[1:], strict=False):
            if r["holds"][f"{better}<{worse}"]:
                pairs.append(f"every stable step of {better} beats every stable step of {worse}")
            else:
                pairs.append(f"the stable ranges of {better} and {worse} overlap")
        at_best = " < ".join(r["best_order"])
        same = "the same order" if r["same_at_best"] else "a different order"
        text = "; ".join(pairs)
        best = f"At each method's best stable step the order is {at_best}, {same}."
        return f"{text[:1].upper()}{text[1:]}. {best}"

    @env.macro
    def tuned(name: str, method: str) -> str:
        """One list item: what ``pgsd tune --method METHOD`` (record ``name``) ran, cost and
        chose, or the pending line while the record is missing."""
        head = f"- `pgsd tune --method {method}`:"
        if name not in records:
            return f"{head} {pending(name, name)}"
        t = records[name]["values"]
        c = t["cost"]
        return (
            f"{head} {c['cells']} cells x {c['seeds']} seeds x {c['steps']} steps and the "
            f"validation ({num(c['sim_steps'])} simulator steps in all), "
            f"{num(c['wall_s'], '.0f')} s on this machine ({c['calls']} compiled calls, "
            f"compiles included), chose alpha = {num(t['alpha'])} (mean cost "
            f"{num(t['score'])}; made by {provenance(name)})."
        )

    @env.macro
    def table(name: str, key: str = "table") -> str:
        """The record's table ({"head": [...], "rows": [[...], ...]}) as Markdown."""
        t = records[name]["values"][key]
        lines = ["| " + " | ".join(t["head"]) + " |", "|" + "---|" * len(t["head"])]
        lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in t["rows"]]
        return "\n".join(lines)

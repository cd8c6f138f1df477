"""The quadruped's figures and summary, from a finished ``pgsd run`` (results.npz).

Counting, per seed, over the sequence of trials (one trial = one jump, outcomes 0 success,
1 did not clear, 2 flipped). The staircase has three identical steps with treads longer than
the robot, so the jump onto step j + 1 from tread j is the jump onto step 1 from the floor: a
*climb* is three successes in a row from the bottom; after a failure the robot starts again
at the bottom, after a climb too.

    failures to the first climb   failures before the trial that completes the first climb
    converged                     at the first trial T with at least CONVERGED_OF successes
                                  among trials T-19..T (CONVERGED_OF of the last 20 jumps)
    failures to convergence       failures in trials 0..T
    climbs after convergence      of the first 20 climb attempts started after T (an attempt
                                  ends at its first failure or at its third success), how
                                  many climbed all three steps (the paper's "13 of 20")

Seeds that never reach an event are counted and left out of that mean. Seeds whose learner
diverged (a non-finite gradient, e.g.) are left out entirely and counted in the table.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pgsd_jax import files, stats
from pgsd_jax.envs.quadruped import jump, plots
from pgsd_jax.envs.quadruped import survey as sv

WINDOW = 20
CONVERGED_OF = 16
ATTEMPTS = 20
PAPER = {"first_climb": 28, "converged": 59, "climbs_after": 13}


def climbs(outcome) -> tuple[np.ndarray, list[tuple[int, bool]]]:
    """Trials (indices) that complete a climb, and the climb attempts as (first trial, climbed).
    outcome: (trials,) ints."""
    done, attempts, stair, first = [], [], 0, 0
    for i, o in enumerate(np.asarray(outcome)):
        if stair == 0:
            first = i
        if o == jump.SUCCESS:
            stair += 1
            if stair == 3:
                done.append(i)
                attempts.append((first, True))
                stair = 0
        else:
            attempts.append((first, False))
            stair = 0
    return np.asarray(done, int), attempts


def seed_summary(outcome) -> dict:
    """The counts of the module docstring for one seed's outcomes (trials,); NaN if not reached."""
    outcome = np.asarray(outcome)
    fail = np.cumsum(outcome != jump.SUCCESS)
    done, attempts = climbs(outcome)
    out = {"first_climb": np.nan, "converged_trial": np.nan, "converged": np.nan}
    out.update(climbs_after=np.nan, jumps_after=np.nan)
    if done.size:
        out["first_climb"] = float(fail[done[0]])
    ok = np.convolve(outcome == jump.SUCCESS, np.ones(WINDOW), "valid")  # ok[j]: trials j..j+19
    hit = np.flatnonzero(ok >= CONVERGED_OF)
    if hit.size:
        T = int(hit[0]) + WINDOW - 1
        out["converged_trial"], out["converged"] = float(T), float(fail[T])
        after = [climbed for first, climbed in attempts if first > T][:ATTEMPTS]
        if len(after) == ATTEMPTS:
            out["climbs_after"] = float(sum(after))
        if outcome.size >= T + 1 + WINDOW:
            out["jumps_after"] = float(np.sum(outcome[T + 1 : T + 1 + WINDOW] == jump.SUCCESS))
    return out


def method_summary(outcome) -> dict:
    """Per key: the per-seed values (seeds,) over a (seeds, trials) outcome array."""
    rows = [seed_summary(o) for o in np.asarray(outcome)]
    return {k: np.array([r[k] for r in rows]) for k in rows[0]}


def methods_in(results: dict) -> list[str]:
    return [k[: -len("_outcome")] for k in results if k.endswith("_outcome")]


def kept_outcomes(results: dict, name: str) -> np.ndarray:
    """The (kept seeds, trials) outcomes of a method: seeds that diverged are left out."""
    outcome = np.asarray(results[f"{name}_outcome"])
    diverged = np.asarray(results.get(f"{name}_diverged", np.zeros(len(outcome), bool)), bool)
    return outcome[~diverged]


def _fmt(x) -> str:
    x = np.asarray(x, float)
    n = int(np.isfinite(x).sum())
    if n == 0:
        return f"not reached (0 of {x.size} seeds)"
    mean, lo, hi = stats.mean_ci(x)
    ci = f" [{lo:.1f}, {hi:.1f}]" if n > 1 else ""
    missing = f", n/a on {x.size - n} of {x.size} seeds" if n < x.size else ""
    return f"{mean:.1f}{ci}{missing}"


def summary_markdown(results: dict, survey: str | None = None) -> str:
    """summary.md: per method the counts with 95% CIs beside the paper's numbers."""
    lines = [
        "# Quadruped front-leg jump onto three steps (paper Section IV-C)",
        "",
        "One trial = one jump from a new random start. A climb = three successful jumps in a",
        "row from the bottom (a failure restarts at the bottom). Converged = the first trial at",
        f"which at least {CONVERGED_OF} of the last {WINDOW} jumps succeeded. Climbs after",
        f"convergence = how many of the next {ATTEMPTS} climb attempts climbed all three steps.",
        "Mean [95% CI, Student t] over seeds; n/a: the seed never got there, or (last two",
        "columns) had too few trials left after converging.",
        "",
        "| method | failures to first climb | failures to convergence | climbs of 20 after "
        "convergence | successful jumps of 20 after convergence | first trials' success |",
        "|---|---|---|---|---|---|",
        f"| paper (LittleDog, 1 run) | {PAPER['first_climb']} | {PAPER['converged']} | "
        f"{PAPER['climbs_after']} | - | - |",
    ]
    for name in methods_in(results):
        outcome = kept_outcomes(results, name)
        n_all = len(results[f"{name}_outcome"])
        if len(outcome) == 0:
            lines.append(f"| {name} | all {n_all} seeds diverged | | | | |")
            continue
        s = method_summary(outcome)
        early = np.mean(outcome[:, :WINDOW] == jump.SUCCESS, axis=1)
        gone = f", {n_all - len(outcome)} diverged" if len(outcome) < n_all else ""
        lines.append(
            f"| {name} ({len(outcome)} seeds{gone}, {outcome.shape[1]} trials) | "
            f"{_fmt(s['first_climb'])} | {_fmt(s['converged'])} | {_fmt(s['climbs_after'])} | "
            f"{_fmt(s['jumps_after'])} | {_fmt(100 * early)} % |"
        )
    lines += ["", "Outcomes over all trials (success / did not clear / flipped), all seeds:", ""]
    for name in methods_in(results):
        o = kept_outcomes(results, name)
        counts = [int(np.sum(o == k)) for k in range(3)]
        lines.append(f"- {name}: {counts[0]} / {counts[1]} / {counts[2]}")
    if survey:
        lines += ["", "## The exact gradient through contact", "", survey]
    return "\n".join(lines) + "\n"


def values(results: dict, gradients: dict | None = None) -> dict:
    """The numbers of summary.md as data (for a record), per method: the per-seed counts and
    their [mean, lo, hi] (NaN left out), how many seeds reached each event, the success rate of
    the first WINDOW trials and over all trials, the outcome counts; with ``gradients`` (the
    arrays of gradients.npz) the exact-gradient survey's counts."""
    out = {
        "paper": PAPER,
        "definitions": {"window": WINDOW, "converged_of": CONVERGED_OF, "attempts": ATTEMPTS},
        "methods": {},
    }
    for name in methods_in(results):
        outcome = kept_outcomes(results, name)
        entry = {"seeds": int(len(outcome)), "trials": int(outcome.shape[1]) if outcome.size else 0}
        if len(outcome):
            s = method_summary(outcome)
            for key in ("first_climb", "converged", "climbs_after", "jumps_after"):
                entry[key] = list(stats.mean_ci_floats(s[key]))
                entry[f"{key}_reached"] = int(np.isfinite(s[key]).sum())
            entry["early_success"] = list(
                stats.mean_ci_floats(np.mean(outcome[:, :WINDOW] == jump.SUCCESS, axis=1))
            )
            entry["success_rate"] = float(np.mean(outcome == jump.SUCCESS))
            entry["outcomes"] = [int(np.sum(outcome == k)) for k in range(3)]
        out["methods"][name] = entry
    if gradients is not None:
        out["gradients"] = sv.counts(gradients)
    return out


def write_all(out: Path, cfg) -> None:
    """success_rate.png, failures_hist.png, jumps.png and summary.md in ``out``."""
    results = files.load_npz(out / "results.npz")
    if not methods_in(results):
        return
    kept = {m: kept_outcomes(results, m) for m in methods_in(results)}
    plots.success_rate(out, kept)
    plots.failures_histogram(
        out, {m: method_summary(o) for m, o in kept.items() if len(o)}, PAPER["first_climb"]
    )
    plots.strip(out, results, cfg.env)
    survey = None
    if (out / "gradients.npz").exists():
        survey = sv.describe(files.load_npz(out / "gradients.npz"))
    (out / "summary.md").write_text(summary_markdown(results, survey))

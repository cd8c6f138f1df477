"""A run's summary table, from its saved results: ``summary.md``.

    summary.md  per method: parameters, mean cost over the last pass with its 95% CI, steps to
                the common target and the mean cost over the run (per seed, mean with 95% CI
                over the seeds that did not diverge; seeds that never reach the target counted
                as n/a), simulator steps per update, wall time, time per update after compiling,
                diverged seeds

The common target of a run is TARGET_FACTOR (2) times the lowest mean final cost (mean one-step
cost over the last pass) among its learning methods (controllers such as lqr do not learn: they
are timed, but they do not set the target, which they would put out of every learner's reach on
a short run); a seed's steps to target is the step after which
every 20-step bin's mean cost stays below it (pgsd_jax.stats.time_to_target). The mean cost over
the run is the area under the seed's learning curve divided by its length.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from pgsd_jax import files, stats

BIN = 20
TARGET_FACTOR = stats.TARGET_FACTOR


def _ci(x, fmt="{:.3e}"):
    mean, lo, hi = stats.mean_ci(np.asarray(x, np.float64))
    if not np.isfinite(mean):
        return "n/a"
    if not np.isfinite(lo):
        return fmt.format(mean)
    return f"{fmt.format(mean)} ({fmt.format(lo)}..{fmt.format(hi)})"


def run_target(results: dict, methods, last: int, factor: float = TARGET_FACTOR) -> float:
    """The run's common target: ``factor`` times the lowest mean final cost (over the last
    ``last`` steps, seeds that did not diverge) among ``methods``."""
    finals = {}
    for name in methods:
        cost, _ = stats.masked_cost(results, name)
        finals[name] = stats.mean_ci(cost[:, -last:].mean(axis=1))[0]
    if not np.isfinite(list(finals.values())).any():
        return float("nan")  # every seed of every method diverged: no target to time
    return stats.common_target(finals, factor)


def speed_text(cost, diverged, target: float, bin: int = BIN) -> str:
    """'mean (lo..hi)' of the steps to ``target`` over the seeds that reach it, and how many
    of the seeds that did not diverge never do: '460 (440..480)', '520 (480..560); n/a 2 of 18',
    'n/a: 18 of 18'. cost: (seeds, T) with diverged seeds NaN; diverged: (seeds,) bool."""
    if not np.isfinite(target):
        return "n/a (no target)"
    steps = stats.time_to_target(cost, target, min(bin, cost.shape[1]))  # short run: one bin
    reached = steps[~np.isnan(steps)]
    never = int(np.sum(np.isnan(steps) & ~np.asarray(diverged, bool)))
    live = int(np.sum(~np.asarray(diverged, bool)))
    if not reached.size:
        return f"n/a: {never} of {live}"
    return _ci(reached, "{:.0f}") + (f"; n/a {never} of {live}" if never else "")


def target_methods(meta: dict) -> list[str]:
    """The methods that set a run's target: its learners (controllers such as lqr, planned once
    from the model, do not learn and are timed but do not set it), or every method if none
    learns."""
    methods = meta["config"]["methods"]
    return [m for m in methods if not _is_controller(meta, m)] or list(methods)


def summary_table(results: dict, meta: dict, last: int) -> list[str]:
    """The summary's markdown table, one row per method in the run's order."""
    methods = meta["config"]["methods"]
    target = run_target(results, target_methods(meta), last)
    head = (
        f"| method | parameters | mean cost, last {last} steps (95% CI) | steps to target "
        f"{target:.3e} (95% CI; n/a: never below) | mean cost over the run (95% CI) | "
        "simulator steps per update | wall time (s) | time per update after compiling (ms, all "
        "seeds) | diverged seeds |"
    )
    lines = [head, "|" + "---|" * 9]
    for name in methods:
        cost, diverged = stats.masked_cost(results, name)
        final = cost[:, -last:].mean(axis=1)
        per_update = meta.get("update_time_ms", {}).get(name)
        steps = meta.get("steps_per_update", {}).get(name)
        if _is_controller(meta, name):
            per_update_text, steps_text = "— (no updates)", "— (planned once from the model)"
        else:
            per_update_text = "n/a" if per_update is None else f"{per_update:.3g}"
            steps_text = "n/a" if steps is None else f"{steps:g}"
        lines.append(
            f"| {name} | {meta.get('n_params', {}).get(name, 'n/a')} | {_ci(final)} | "
            f"{speed_text(cost, diverged, target)} | {_ci(stats.area_under_curve(cost))} | "
            f"{steps_text} | {meta['wall_time_s'][name]:.1f} | "
            f"{per_update_text} | {int(diverged.sum())} of {len(diverged)} |"
        )
    return lines


def write_summary(out: str | Path, last: int) -> Path:
    """Write out/summary.md from results.npz and meta.json. last: steps of the last pass."""
    out = Path(out)
    results = files.load_npz(out / "results.npz")
    meta = json.loads((out / "meta.json").read_text())
    cfg = meta["config"]
    initial = float(np.mean(results["pd_eval_cost"]))
    lines = [
        f"# {cfg['task']}: {', '.join(cfg['methods'])}",
        "",
        f"{cfg['seeds']} seeds x {cfg['steps']} steps (H = {_horizon(meta)}), root seed "
        f"{cfg['seed']}; git {meta['git_commit']}. Initial PD controller: mean one-step cost "
        f"{initial:.3e} over one pass.",
        "",
        *summary_table(results, meta, last),
        "",
        "Mean cost over the last pass: per seed, the mean one-step cost over the last "
        f"{last} steps, then mean and Student-t 95% CI over the seeds that did not diverge. "
        f"Steps to target: the target is {TARGET_FACTOR:g} x the lowest mean final cost among "
        "the learning methods of this run (a controller such as lqr, which does not learn, is "
        "timed but does not set it); per seed, the step after which every "
        f"{BIN}-step bin's mean cost stays below it (a seed that dips below and comes back above "
        "is timed from after its last excursion), then mean and Student-t 95% CI over the seeds "
        "that reach it; n/a: seeds (not diverged) whose last bin is not below it. Mean cost over "
        "the run: per seed, the mean one-step cost over all steps (the area under its learning "
        "curve divided by its length), mean and CI over the seeds that did not diverge. "
        "Simulator steps per update: (1 + replays) H, "
        "resets, replays and finite-difference perturbations included (forward-mode tangents of "
        "the exact gradient are not steps). Wall time: the method's whole run over all seeds, "
        "compiling included; time per update: the chunks after the first, all seeds at once. "
        "Parameters: the policy's free entries; for lqr, its time-varying gains and feedforward "
        "(T m (n + 1)).",
    ]
    lines += comparisons(results, cfg["methods"])
    lines += ["", "Settings:"]
    for name in cfg["methods"]:
        m = cfg["method"].get(name, {})
        shown = {"alpha": m.get("alpha")} | m.get("options", {})
        if not _is_controller(meta, name):
            shown["optimizer"] = m.get("optimizer")
        shown = {k: v for k, v in shown.items() if v is not None}
        lines.append(f"- {name}: " + (", ".join(f"{k} = {v}" for k, v in shown.items()) or "-"))
    (out / "summary.md").write_text("\n".join(lines) + "\n")
    return out / "summary.md"


def comparisons(results: dict, methods, reference: str = "pgsd", bin: int = BIN) -> list[str]:
    """Lines comparing ``reference``'s curve with each other method's: in how many 20-step bins
    its mean lies inside the other's 95% CI band, and the ratio of mean costs over the run."""
    if f"{reference}_cost" not in results:
        return []

    def curve(name):
        cost, _ = stats.masked_cost(results, name)
        return cost, stats.mean_ci(stats.binned(cost, bin))

    ref_cost, (ref_mean, _, _) = curve(reference)
    lines = ["", f"Curves against {reference} ({bin}-step bins):", ""]
    for name in methods:
        if name == reference:
            continue
        cost, (mean, lo, hi) = curve(name)
        inside = int(np.sum((ref_mean >= lo) & (ref_mean <= hi)))
        ratio = np.nanmean(ref_cost) / np.nanmean(cost) if np.isfinite(cost).any() else np.nan
        lines.append(
            f"- {reference}'s mean inside {name}'s 95% band in {inside} of {len(mean)} bins; "
            f"below the band in {int(np.sum(ref_mean < lo))}, above in "
            f"{int(np.sum(ref_mean > hi))}; mean cost over the run {reference} / {name} = "
            f"{ratio:.3g}"
        )
    return lines


def _is_controller(meta: dict, name: str) -> bool:
    """Whether method ``name`` of a run was a controller (such as lqr): the config it saved has
    no step size for it (every learner's has one)."""
    return meta["config"]["method"].get(name, {}).get("alpha") is None


def _horizon(meta) -> str:
    H = meta["config"].get("problem", {}).get("H")
    return str(H) if H is not None else "the task's"

"""``pgsd suggest-s``: propose a sign matrix S from Jacobians along the initial policy's run.

    pgsd suggest-s [CONFIG] [--windows N] [--seeds N] [--steps T] [--perturb H]
                   [--threshold 0.7] [--out DIR] [--set K=V]

Prints the suggestion with its agreement statistics; --out also writes DIR/suggest_s.json.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pgsd_jax import files
from pgsd_jax.cli.common import err, resolve_config
from pgsd_jax.experiments import compare


def add_parser(sub) -> None:
    p = sub.add_parser(
        "suggest-s",
        help="propose a sign matrix S from Jacobians along the "
        "initial policy's run, with agreement statistics and warnings",
    )
    p.add_argument("config", nargs="?", help="experiment TOML (default: configs/arm.toml)")
    p.add_argument("--windows", type=int, default=20, help="windows per seed (default 20)")
    p.add_argument("--seeds", type=int, default=2, help="seeds (default 2)")
    p.add_argument(
        "--steps",
        type=int,
        help="steps of the run the windows are spread over (default: one pass of the task)",
    )
    p.add_argument(
        "--perturb",
        type=float,
        metavar="H",
        help="no model: Jacobians from "
        "replays with each control perturbed by +-H (central differences)",
    )
    p.add_argument(
        "--threshold",
        type=float,
        default=0.7,
        help="warn when the second control "
        "is at least this fraction of the dominant one (default 0.7)",
    )
    p.add_argument("--out", help="also write suggest_s.json here")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.set_defaults(handler=run, methods=None)


def run(args) -> int:
    steps_arg, args.steps = args.steps, None  # --steps spreads the windows; the run is the config's
    path, cfg = resolve_config(args)
    r = compare.suggest(cfg, args.windows, steps_arg, args.perturb, args.threshold)
    sug, problem, rows, current = r["suggestion"], r["problem"], r["rows"], r["current"]
    print(
        f"{cfg.task}: S from {r['how']}, {r['shape'][0]} seeds x {r['shape'][1]} windows of the "
        f"initial policy, H = {problem.H}"
    )
    print("S = " + str(sug.S.astype(int).tolist()))
    print(
        "state | suggested row | mean d s/d u over pairs | 2nd/1st | agreement | config S row "
        "| its agreement"
    )
    for i in range(problem.task.n):
        cur = np.nanmean(current[:, i]) if np.isfinite(current[:, i]).any() else np.nan
        print(
            f"s[{i}]{' (cost)' if rows[i] else '       '} | {sug.S[i].astype(int).tolist()} | "
            f"{np.array2string(sug.strength[i], precision=3)} | {sug.ratio[i]:.2f} | "
            f"{100 * sug.agreement[i]:.0f}% | {np.asarray(problem.S[i]).astype(int).tolist()} "
            f"| {100 * cur:.0f}%"
        )
    for message in r["warnings"]:
        err(f"pgsd: warning: {message}")
    if args.out:
        files.save_json(
            Path(args.out) / "suggest_s.json",
            {
                "S": sug.S,
                "strength": sug.strength,
                "ratio": sug.ratio,
                "agreement": sug.agreement,
                "warnings": sug.warnings,
                "how": r["how"],
            },
        )
    return 0

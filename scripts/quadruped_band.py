"""The quadruped's success band: every start of a grid jumped at every backward shift u (MJX).

    python scripts/quadruped_band.py [--shifts 5] [--speeds 3] [--us 57] [--out runs/quadruped_band]

Starts: the torso centre's shift b0 and forward speed v0 evenly over the config's ranges
(``shift_range`` x ``speed_range``); u evenly over [0, 0.14] m. Writes band.json (per start the
smallest and largest successful u, the successful width, whether the outcomes are ordered
not-cleared < success < flipped; the fractions over the grid; provenance) and band.png.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

import pgsd_jax.envs.quadruped as quadruped
from pgsd_jax import files
from pgsd_jax.envs.quadruped import plots, survey
from pgsd_jax.experiments import provenance


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--shifts", type=int, default=5, help="b0 values over shift_range (5)")
    p.add_argument("--speeds", type=int, default=3, help="v0 values over speed_range (3)")
    p.add_argument("--us", type=int, default=57, help="u values over [0, 0.14] m (57)")
    p.add_argument("--out", default="runs/quadruped_band")
    args = p.parse_args(argv)
    cfg = quadruped.Config()
    b0 = np.linspace(*cfg.shift_range, args.shifts)
    v0 = np.linspace(*cfg.speed_range, args.speeds)
    starts = np.array([[b, v] for b in b0 for v in v0])
    us = np.linspace(0.0, 0.14, args.us)
    grid = survey.outcome_grid(quadruped.make_params(cfg), starts, us)
    band = survey.success_band(grid["outcome"], us)
    out = Path(args.out)
    data = {"starts": starts, "us": us, **grid, **band}
    files.save_json(out / "band.json", {**data, "provenance": provenance.stamp()})
    plots.band_map(out, grid["outcome"], us, starts)
    print(
        f"{len(starts)} starts x {len(us)} shifts: a success from {band['starts_with_success']:.0%}"
        f" of starts; successful width {np.nanmean(band['width']) * 100:.2f} cm on average "
        f"(min {np.min(band['width']) * 100:.2f}); ordered rows {int(band['ordered'].sum())} of "
        f"{len(starts)}; wrote {out}/band.json, band.png"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Regenerate every figure the README and docs/ show, into docs/figures/.

    python scripts/docs_figures.py [--only arm,car,...] [--list]

Each figure comes from the command that its docs page opens with; this script runs those
commands (into runs/docs/...) and copies the figures they write into docs/figures/ under the
names the pages use. Long: the car's run alone takes several minutes on 2 cores, APG longer.
"""

from __future__ import annotations

import argparse
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = Path("runs/docs")
PGSD = [sys.executable, "-m", "pgsd_jax.cli"]
PY = [sys.executable]

# name: (command, {figure written by it: name in docs/figures})
JOBS = {
    "arm": (PGSD + ["run", "--out", f"{OUT}/arm"], {"arm/curves.png": "arm_curves.png"}),
    "arm_baselines": (
        PGSD
        + [
            "run",
            "configs/arm.toml",
            "--methods",
            "pgsd,exact,reinforce,reinforce_noreset,finite_diff,lqr",
            "--out",
            f"{OUT}/arm_all",
        ],
        {"arm_all/fig4.png": "arm_fig4.png", "arm_all/fig5.png": "arm_fig5.png"},
    ),
    "arm_compare": (
        PGSD + ["compare", "--out", f"{OUT}/arm_compare"],
        {
            "arm_compare/cosine.png": "arm_compare_cosine.png",
            "arm_compare/jacobians.png": "arm_jacobians.png",
        },
    ),
    "arm_theorem1": (  # needs arm_compare first
        PY + ["scripts/theorem1.py", "--compare", f"{OUT}/arm_compare"],
        {"arm_compare/theorem1.png": "arm_theorem1.png"},
    ),
    "arm_s_robustness": (
        PY + ["scripts/s_robustness.py", "--out", f"{OUT}/arm_s_robustness"],
        {"arm_s_robustness/s_robustness.png": "arm_s_robustness.png"},
    ),
    "car": (
        PGSD + ["run", "configs/car.toml", "--out", f"{OUT}/car"],
        {f"car/fig{i}.png": f"car_fig{i}.png" for i in (7, 8, 9)},
    ),
    "native_vs_mjx": (
        PY + ["scripts/native_vs_mjx.py", "--out", f"{OUT}/native_vs_mjx"],
        {"native_vs_mjx/curves.png": "native_vs_mjx.png"},
    ),
    "native_vs_mjx_car": (
        PY
        + [
            "scripts/native_vs_mjx.py",
            "configs/car.toml",
            "--bin",
            "50",
            "--set",  # the step size the page's numbers were measured with
            "method.pgsd.alpha=0.003",
            "--out",
            f"{OUT}/native_vs_mjx_car",
        ],
        {"native_vs_mjx_car/curves.png": "native_vs_mjx_car.png"},
    ),
    "apg_vs_pgsd": (  # PGSD at the config's step size, APG tuned by the same procedure
        PGSD
        + ["peers", "configs/arm.toml", "--methods", "pgsd,apg", "--fixed", "pgsd"]
        + ["--budget", "apg=10240", "--seeds", "20", "--method-seeds", "apg=2"]
        + ["--out", f"{OUT}/apg_vs_pgsd"],
        {"apg_vs_pgsd/peers.png": "apg_vs_pgsd.png"},
    ),
    "mjcf_reacher": (
        PGSD
        + ["run", "configs/mjcf_reacher.toml", "--seeds", "20", "--methods", "pgsd,exact"]
        + ["--out", f"{OUT}/mjcf_reacher"],
        {"mjcf_reacher/curves.png": "mjcf_reacher_curves.png"},
    ),
    "mjcf_pusher": (  # on native MuJoCo C: MJX's forward-mode learner stalls there (mjcf.md)
        PGSD
        + ["run", "configs/mjcf_pusher.toml", "--seeds", "20", "--methods", "pgsd,exact"]
        + ["--set", "env.backend=native", "--out", f"{OUT}/mjcf_pusher_native"],
        {"mjcf_pusher_native/curves.png": "mjcf_pusher_curves.png"},
    ),
    "model_error_arm_sweep": (  # the arm's model-error sweep, every cell tuned first
        PGSD
        + ["sweep", "configs/sweeps/model_error_arm.toml", "--quiet"]
        + ["--out", f"{OUT}/model_error_arm"],
        {},
    ),
    "model_error_arm": (  # needs model_error_arm_sweep first
        PGSD
        + ["plot", f"{OUT}/model_error_arm", "--x", "scale.body_mass", "--by", "method,at"]
        + ["--out", f"{OUT}/model_error_arm/versus.png"],
        {"model_error_arm/versus.png": "model_error_arm.png"},
    ),
    "model_error_car_sweep": (  # the car's: not tuned per cell (see the sweep file), long
        PGSD
        + ["sweep", "configs/sweeps/model_error_car.toml", "--quiet"]
        + ["--out", f"{OUT}/model_error_car"],
        {},
    ),
    "model_error_car": (  # needs model_error_car_sweep first
        PGSD
        + ["plot", f"{OUT}/model_error_car", "--x", "scale.geom_friction"]
        + ["--out", f"{OUT}/model_error_car/versus.png"],
        {"model_error_car/versus.png": "model_error_car.png"},
    ),
}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--only", help=f"comma-separated jobs (default all): {', '.join(JOBS)}")
    p.add_argument("--list", action="store_true", help="print the commands and exit")
    args = p.parse_args(argv)
    names = [n.strip() for n in args.only.split(",")] if args.only else list(JOBS)
    unknown = sorted(set(names) - set(JOBS))
    if unknown:
        p.error(f"--only: unknown job(s) {unknown}; expected some of {list(JOBS)}")
    for name in names:
        command, figures = JOBS[name]
        head = ["pgsd"] if command[:3] == PGSD else ["python"]
        shown = shlex.join(head + command[len(PGSD) if head == ["pgsd"] else 1 :])
        print(f"[{name}] {shown}", flush=True)
        if args.list:
            continue
        subprocess.run(command, cwd=ROOT, check=True)
        for source, target in figures.items():
            shutil.copyfile(ROOT / OUT / source, ROOT / "docs" / "figures" / target)
            print(f"[{name}] docs/figures/{target}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

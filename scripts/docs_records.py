"""Regenerate every record, table and figure the README and docs/ show.

    python scripts/docs_records.py [--only arm,car,...] [--list] [--slow]

Each job runs the command a page opens with (into runs/docs/...), copies the figures it writes
into docs/figures/ under the names the pages use, and turns its output files into records
(docs/results/NAME.json: the numbers with the command's provenance, pgsd_jax.experiments.
records), which the pages include through mkdocs-macros. Jobs marked slow (tens of minutes
here) run only with --slow or when named by --only; their last records stay until then.
``--list`` prints every job's command, its records and whether it is slow.
"""

from __future__ import annotations

import argparse
import json
import re
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pgsd_jax.envs.car as car
from pgsd_jax import files
from pgsd_jax.analysis import compare_report
from pgsd_jax.envs.quadruped import report as quadruped_report
from pgsd_jax.experiments import claims, config, records
from pgsd_jax.experiments.procedures import tune_record
from pgsd_jax.experiments.sweeps import table, versus

ROOT = Path(__file__).resolve().parents[1]
OUT = Path("runs/docs")
PGSD = [sys.executable, "-m", "pgsd_jax.cli"]
PLAYGROUND_IDS = (
    ("cartpole_balance", "CartpoleBalance"),
    ("point_mass", "PointMass"),
    ("reacher_easy", "ReacherEasy"),
)  # (record name, Playground env id) of the control-suite tasks the docs compare on
PY = [sys.executable]


def run_record(folder):
    def make():
        out = ROOT / OUT / folder
        return {**records.run_summary(out), "_measured": records.run_provenance(out)}

    return make


def tune_values(folder):
    def make():
        record = json.loads((ROOT / OUT / folder / "tune.json").read_text())
        return {
            "_command": record["provenance"]["command"],  # as it ran (--write, its --out)
            "_measured": record["provenance"],
            "method": record["method"],
            "alpha": record["alpha"],
            "score": record["score"],
            "cost": record["cost"],
            "validation": record["validation"],
            "edges": record["edges"],
            "curve": tune_record.grid_curve(record),
        }

    return make


def ranking_record(*folders):
    def make():
        grids = [json.loads((ROOT / OUT / f / "tune.json").read_text()) for f in folders]
        curves = [tune_record.grid_curve(grid) for grid in grids]
        return tune_record.ranking(curves)

    return make


def quadruped_record(folder):
    def make():
        results = files.load_npz(ROOT / OUT / folder / "results.npz")
        path = ROOT / OUT / folder / "gradients.npz"
        gradients = files.load_npz(path) if path.exists() else None
        summary = records.run_summary(ROOT / OUT / folder)
        measured = records.run_provenance(ROOT / OUT / folder)
        return {**summary, "jumps": quadruped_report.values(results, gradients),
                "_measured": measured}  # fmt: skip

    return make


def car_record(folder):
    """The car run's numbers: the run summary, the mean cost over the first lap, 10-20 s,
    20-30 s, the last lap and the whole run, and when each method's 1 s mean cost stays below
    the initial PD controller's over the same second of the lap (records.pass_level)."""

    def make():
        out = ROOT / OUT / folder
        meta = json.loads((out / "meta.json").read_text())
        env = config.from_saved(meta["config"]).env
        steps, lap, hz = meta["config"]["steps"], env.period, round(1 / env.control_dt)
        spans = {
            "first_lap": (0, lap),
            "s10_20": (10 * hz, 20 * hz),
            "s20_30": (20 * hz, 30 * hz),
            "last_lap": (steps - lap, steps),
            "whole": (0, steps),
        }
        summary = records.run_summary(out)
        level = records.pass_level(files.load_npz(out / "results.npz"), steps)
        below = records.time_below(out, summary["pd"][0] if level is None else level, hz)
        return {
            **summary,
            "_measured": records.run_provenance(out),
            "lap_steps": lap,
            "lap_s": lap * env.control_dt,
            "track_length_m": car.make_track(env).length,
            "points": len(env.points),
            "hz": hz,
            "windows": records.windows(out, spans),
            "below_pd_s": {m: {"s": [None if x is None else x / hz for x in v["steps"]],
                               "never": v["never"]} for m, v in below.items()},
            "below_pd_aligned": level is not None,
        }  # fmt: skip

    return make


def compare_record(folder):
    return lambda: compare_report.values(files.load_npz(ROOT / OUT / folder / "compare.npz"))


def json_record(path, drop=("provenance",)):
    """A command's own JSON output (its provenance gives the record's command)."""

    def make():
        data = json.loads((ROOT / OUT / path).read_text())
        measured = data.get("provenance") or {}
        ran = measured.get("command")
        data = {k: v for k, v in data.items() if k not in drop}
        return {**data, **({"_command": ran, "_measured": measured} if ran else {})}

    return make


def scores_record(folder, file="gym_scores.json", key="gym"):
    """A benchmark task's run: its run summary (the surrogate's costs) and the benchmark's own
    scores beside it (gym_scores.json: every method's Gymnasium return with its CI against the
    registered threshold; playground_scores.json: Playground's return), under ``key``."""

    def make():
        out = ROOT / OUT / folder
        scores = json.loads((out / file).read_text())
        return {**records.run_summary(out), key: scores, "_measured": records.run_provenance(out)}

    return make


def gym_record(folder):
    """:func:`scores_record` of a Gymnasium task's run."""
    return scores_record(folder)


def sweep_record(folder, x=None):
    """A sweep store's table (pgsd table's rows) and, with ``x``, the versus data of pgsd plot
    --x (final cost and steps to target against that key, crossings with the reference)."""

    def make():
        root = ROOT / OUT / folder
        values = {"rows": table.table_rows(root)}
        if x is not None:
            values["versus"] = versus.versus(root, x)
        return values

    return make


def tuned(*pairs):
    """``--set method.M.alpha=A`` for each (method, tune folder): the step its tune chose
    (read when the job runs, after the tune jobs it needs)."""

    def flags():
        out = []
        for method, folder in pairs:
            alpha = json.loads((ROOT / OUT / folder / "tune.json").read_text())["alpha"]
            out += ["--set", f"method.{method}.alpha={alpha!r}"]
        return out

    return flags


def runs_record(**folders):
    """run_summary of several runs, by label (the policies page's linear against residual)."""

    def make():
        out = {label: records.run_summary(ROOT / OUT / f) for label, f in folders.items()}
        return {**out, "_measured": records.run_provenance(ROOT / OUT / list(folders.values())[-1])}

    return make


def claims_record():
    """The paper's claims against the records already written (run it last)."""
    found = records.load_all()
    values = {k: v["values"] for k, v in found.items()}
    return {"claims": claims.claims(values, values["constants"]["paper"])}


def band_record(folder):
    def make():
        band = json.loads((ROOT / OUT / folder / "band.json").read_text())
        measured = band.pop("provenance")
        return {**band, "_command": measured["command"], "_measured": measured}

    return make


RESIDUAL = ("--set", "policy.kind=residual_mlp")
NATIVE = ("--set", "env.backend=native")


def tune_job(config, method, folder, extra=(), write=True):
    """``pgsd tune`` into runs/docs/FOLDER (``--write``: the choice into the config, as the
    config's own step sizes are made; not for a variant such as another policy)."""
    flags = ["--write"] if write else []
    return {
        "command": PGSD
        + ["tune", config, "--method", method, *extra, *flags, "--out", f"{OUT}/{folder}"],
        "records": {folder: tune_values(folder)},
        "slow": True,
    }


def tune_jobs(*models, methods=("pgsd", "exact"), extra=()):
    """:func:`tune_job` of each method on each of ``models`` (configs/MODEL.toml), named
    tune_MODEL_METHOD, as the run jobs that need them expect; ``extra``: flags of each."""
    return {
        f"tune_{model}_{method}": tune_job(
            f"configs/{model}.toml", method, f"tune_{model}_{method}", extra
        )
        for model in models
        for method in methods
    }


def ars_job(name: str, env_id: str, *flags: str) -> dict:
    """{playground_ars_NAME: the job}: ``pgsd playground-ars`` on ``env_id`` at PPO's budget
    of the docs (4,915,200 env steps), three seeds, with ``flags``."""
    job = f"playground_ars_{name}"
    command = PGSD + ["playground-ars", "--id", env_id, "--budget", "4915200", "--seeds", "3"]
    return {
        job: {
            "command": command + [*flags, "--out", f"{OUT}/{job}"],
            "records": {job: json_record(f"{job}/playground_ars.json")},
            "slow": True,
        }
    }


def point_mass_window_jobs(H):
    """PointMass at horizon H, PGSD only: its tune (not written into the config) and the run at
    the step the tune chose, into the records tune_playground_point_mass_hH_pgsd and
    playground_point_mass_hH (docs/tasks/playground.md)."""
    name, tune = f"playground_point_mass_h{H}", f"tune_playground_point_mass_h{H}_pgsd"
    config, window = "configs/playground_point_mass.toml", ("--set", f"env.H={H}")
    return {
        tune: tune_job(config, "pgsd", tune, window, write=False),
        name: {
            "command": PGSD
            + ["run", config, *window, "--methods", "pgsd", "--out", f"{OUT}/{name}"],
            "extra": tuned(("pgsd", tune)),
            "records": {name: scores_record(name, "playground_scores.json", "playground")},
            "needs": [tune],
            "slow": True,
        },
    }


def mjcf_run_job(model, folder, *extra, seeds=20):
    """PGSD and the exact gradient on configs/MODEL.toml, ``seeds`` seeds, into
    runs/docs/FOLDER: the record MODEL and the figure MODEL_curves.png (docs/tasks/mjcf.md)."""
    return {
        "command": PGSD
        + ["run", f"configs/{model}.toml", "--seeds", str(seeds), "--methods", "pgsd,exact"]
        + list(extra)
        + ["--out", f"{OUT}/{folder}"],
        "figures": {f"{folder}/curves.png": f"{model}_curves.png"},
        "records": {model: run_record(folder)},
        "slow": True,
    }


def step_sizes_jobs(*models, methods=("pgsd", "exact")):
    """MODEL_step_sizes per model: ``pgsd plot`` of the tune_MODEL_METHOD grids (as
    :func:`tune_jobs` names them) into the figure MODEL_step_sizes.png and its ranking record."""
    jobs = {}
    for model in models:
        name, folders = f"{model}_step_sizes", [f"tune_{model}_{m}" for m in methods]
        command = PGSD + ["plot", *(a for f in folders for a in ("--tune", f"{OUT}/{f}"))]
        jobs[name] = {
            "command": command + ["--out", f"{OUT}/{name}.png"],
            "figures": {f"{name}.png": f"{name}.png"},
            "records": {name: ranking_record(*folders)},
            "needs": folders,
        }
    return jobs


def bench_job(section, slow=True):
    """``pgsd bench --only SECTION`` into runs/docs/bench_SECTION: the record bench_SECTION, the
    section's measurements with the load average at its start (docs/performance.md)."""
    folder = f"bench_{section}"
    return {
        "command": PGSD + ["bench", "--only", section, "--out", f"{OUT}/{folder}"],
        "records": {folder: json_record(f"{folder}/bench.json")},
        "slow": slow,
    }


# name: {command, figures {written file under runs/docs: name in docs/figures}, records {name:
# maker}, slow, needs (jobs whose output it reads)}
JOBS = {
    "arm": {
        "command": PGSD + ["run", "--out", f"{OUT}/arm"],
        "figures": {"arm/curves.png": "arm_curves.png"},
        "records": {"arm_run": run_record("arm")},
    },
    "arm_baselines": {
        "command": PGSD
        + ["run", "configs/arm.toml", "--methods"]
        + ["pgsd,exact,reinforce,reinforce_noreset,finite_diff,lqr", "--out", f"{OUT}/arm_all"],
        "figures": {"arm_all/fig4.png": "arm_fig4.png", "arm_all/fig5.png": "arm_fig5.png"},
        "records": {"arm_baselines": run_record("arm_all")},
    },
    "tune_arm_pgsd": {**tune_job("configs/arm.toml", "pgsd", "tune_arm_pgsd"), "slow": False},
    "tune_arm_exact": {**tune_job("configs/arm.toml", "exact", "tune_arm_exact"), "slow": False},
    **step_sizes_jobs("arm"),
    "arm_compare": {
        "command": PGSD + ["compare", "--out", f"{OUT}/arm_compare"],
        "figures": {
            "arm_compare/cosine.png": "arm_compare_cosine.png",
            "arm_compare/jacobians.png": "arm_jacobians.png",
        },
        "records": {"arm_compare": compare_record("arm_compare")},
        "slow": True,
    },
    "arm_theorem1": {
        "command": PGSD + ["theorem1", "--compare", f"{OUT}/arm_compare"],
        "figures": {"arm_compare/theorem1.png": "arm_theorem1.png"},
        "records": {"arm_theorem1": json_record("arm_compare/theorem1.json")},
        "needs": ["arm_compare"],
        "slow": True,
    },
    "arm_s_robustness": {
        "command": PGSD + ["s-robustness", "--out", f"{OUT}/arm_s_robustness"],
        "figures": {"arm_s_robustness/s_robustness.png": "arm_s_robustness.png"},
        "records": {"arm_s_robustness": json_record("arm_s_robustness/s_robustness.json")},
        "slow": True,
    },
    "arm_suggest_s": {
        "command": PGSD + ["suggest-s", "--windows", "5", "--out", f"{OUT}/arm_suggest_s"],
        "records": {"arm_suggest_s": json_record("arm_suggest_s/suggest_s.json")},
    },
    "tune_arm_residual_pgsd": tune_job(
        "configs/arm.toml", "pgsd", "tune_arm_residual_pgsd", RESIDUAL, write=False
    ),
    "tune_arm_residual_exact": tune_job(
        "configs/arm.toml", "exact", "tune_arm_residual_exact", RESIDUAL, write=False
    ),
    "policy_arm": {
        "command": PGSD
        + ["run", "configs/arm.toml", "--methods", "pgsd,exact", *RESIDUAL, "--quiet"]
        + ["--out", f"{OUT}/policy_arm_residual"],
        "extra": tuned(("pgsd", "tune_arm_residual_pgsd"), ("exact", "tune_arm_residual_exact")),
        "figures": {},
        "records": {"policy_arm": runs_record(linear="arm", residual_mlp="policy_arm_residual")},
        "needs": ["arm", "tune_arm_residual_pgsd", "tune_arm_residual_exact"],
        "slow": True,
    },
    "peers_arm": {
        "command": PGSD
        + ["peers", "configs/arm.toml", "--seeds", "5"]
        + ["--methods", "pgsd,exact,reinforce,ars,ppo_linear,ppo_mlp", "--fixed"]
        + ["pgsd,exact,reinforce", "--budget", "ars=2000000,ppo_linear=1000000,ppo_mlp=300000"]
        + ["--out", f"{OUT}/peers_arm"],
        "figures": {"peers_arm/peers.png": "brax_peers.png"},
        "records": {"peers_arm": json_record("peers_arm/peers.json")},
        "slow": True,
    },
    "peers_car": {
        "command": PGSD
        + ["peers", "configs/car.toml", "--seeds", "5", "--eval-keys", "10"]
        + ["--methods", "pgsd,exact,ars,ppo_linear,ppo_mlp", "--fixed", "pgsd,exact"]
        + ["--budget", "ars=1000000,ppo_linear=1000000,ppo_mlp=500000"]
        + ["--alpha0", "ars=0.015,ppo_linear=3e-4", "--grid", "ars.exploration_noise_std=0.1"]
        + ["--tune-frac", "0.5", "--out", f"{OUT}/peers_car"],
        "figures": {"peers_car/peers.png": "brax_peers_car.png"},
        "records": {"peers_car": json_record("peers_car/peers.json")},
        "slow": True,
    },
    "model_error_arm": {
        "command": PGSD
        + ["sweep", "configs/sweeps/model_error_arm.toml", "--quiet", "--out"]
        + [f"{OUT}/model_error_arm"],
        "records": {"model_error_arm": sweep_record("model_error_arm", "scale.body_mass")},
        "slow": True,
    },
    "model_error_car": {
        "command": PGSD
        + ["sweep", "configs/sweeps/model_error_car.toml", "--quiet", "--out"]
        + [f"{OUT}/model_error_car"],
        "records": {"model_error_car": sweep_record("model_error_car", "scale.geom_friction")},
        "slow": True,
    },
    "claims": {
        "command": PY + ["-c", "pass"],  # reads the other records only
        "records": {"claims": claims_record},
    },
    "test_suite": {
        "command": PY + ["scripts/time_suite.py", "--out", f"{OUT}/test_suite"],
        "records": {"test_suite": json_record("test_suite/suite.json")},
        "slow": True,
    },
    "native_vs_mjx_arm": {
        "command": PGSD + ["native-vs-mjx", "--out", f"{OUT}/native_vs_mjx"],
        "figures": {"native_vs_mjx/curves.png": "native_vs_mjx.png"},
        "records": {"native_vs_mjx_arm": json_record("native_vs_mjx/summary.json")},
    },
    "native_vs_mjx_car": {
        "command": PGSD
        + ["native-vs-mjx", "configs/car.toml", "--bin", "50", "--out", f"{OUT}/native_vs_mjx_car"],
        "figures": {"native_vs_mjx_car/curves.png": "native_vs_mjx_car.png"},
        "records": {"native_vs_mjx_car": json_record("native_vs_mjx_car/summary.json")},
        "slow": True,
    },
    "gym_reacher": {
        "command": PY + ["examples/gym_reacher.py", "--out", f"{OUT}/gym_reacher"],
        "records": {"gym_reacher": json_record("gym_reacher/summary.json")},
        "slow": True,
    },
    # Gymnasium's own tasks scored by Gymnasium (docs/tasks/gym.md): the step sizes, then the
    # run with its gym_scores.json
    **tune_jobs("gym_inverted_pendulum_v5", "gym_reacher_v5", methods=("pgsd",)),
    **tune_jobs("gym_inverted_pendulum_v5", methods=("exact",)),
    # Reacher's exact gradient at H = 50: on the default grid (2^-3..2^3 times the step tuned
    # at H = 5, extended) every step size had a tuning seed diverge (theta not finite), so the
    # grid starts lower. The factors multiply the step tuned at H = 5, 0.0481941, given here
    # (the config held it when the record was made; --write then replaced it, and without the
    # --set a re-run would search lower still)
    **tune_jobs(
        "gym_reacher_v5",
        methods=("exact",),
        extra=("--factors=-5,-4,-3,-2,-1", "--set", "method.exact.alpha=0.0481941"),
    ),
    # a seed may end up to twice as costly as alpha 0's: which episodes fall flips with any
    # step (5 tuning seeds: +51% at 3e-6 by one more fall, +62% at 1e-5, the others -2 to -24%)
    **tune_jobs("gym_inverted_double_pendulum_v5", extra=("--worse-tol", "1.0")),
    **{
        model: {
            "command": PGSD + ["run", f"configs/{model}.toml", "--out", f"{OUT}/{model}"],
            "figures": {f"{model}/curves.png": f"{model}_curves.png"},
            "records": {model: gym_record(model)},
            "needs": [f"tune_{model}_pgsd", f"tune_{model}_exact"],
            "slow": True,
        }
        for model in (
            "gym_inverted_pendulum_v5",
            "gym_reacher_v5",
            "gym_inverted_double_pendulum_v5",
        )
    },
    # brax's ARS and PPO on the Gymnasium tasks at the learners' budget (20,000 env steps), every
    # method tuned by the peers procedure, every final linear policy scored by Gymnasium
    # (docs/tasks/gym.md). Five evaluations: PPO's epochs at CPU batches are 5,120 steps, and
    # brax runs at least one per evaluation (4 x 5,120 = 20,480; with 11 it would run 51,200)
    **{
        f"peers_{model}": {
            "command": PGSD
            + ["peers", f"configs/{model}.toml", "--methods", "pgsd,exact,ars,ppo_linear"]
            + ["--budget", "ars=20000,ppo_linear=20000", "--num-evals", "5", "--eval-keys", "10"]
            + ["--out", f"{OUT}/peers_{model}"],
            "figures": {f"peers_{model}/peers.png": f"peers_{model}.png"},
            "records": {
                f"peers_{model}": json_record(f"peers_{model}/peers.json"),
            },
            "slow": True,
        }
        for model in (
            "gym_inverted_pendulum_v5",
            "gym_reacher_v5",
            "gym_inverted_double_pendulum_v5",
        )
    },
    # MuJoCo Playground's control suite scored by Playground's return (docs/tasks/playground.md)
    **tune_jobs("playground_cartpole_balance", "playground_point_mass", "playground_reacher_easy"),
    **step_sizes_jobs(
        "playground_cartpole_balance", "playground_point_mass", "playground_reacher_easy"
    ),
    **{
        model: {
            "command": PGSD + ["run", f"configs/{model}.toml", "--out", f"{OUT}/{model}"],
            "figures": {f"{model}/curves.png": f"{model}_curves.png"},
            "records": {model: scores_record(model, "playground_scores.json", "playground")},
            "needs": [f"tune_{model}_pgsd", f"tune_{model}_exact"],
            "slow": True,
        }
        for model in (
            "playground_cartpole_balance",
            "playground_point_mass",
            "playground_reacher_easy",
        )
    },
    # PointMass: PGSD's signs against the true Jacobians along its own run (why it ends below
    # the exact gradient there; docs/tasks/playground.md)
    "playground_point_mass_compare": {
        "command": PGSD
        + ["compare", "configs/playground_point_mass.toml", "--estimators", "pgsd,exact"]
        + ["--out", f"{OUT}/playground_point_mass_compare"],
        "records": {
            "playground_point_mass_compare": compare_record("playground_point_mass_compare")
        },
        "slow": True,
    },
    # PointMass with shorter windows (H = 5, 10 steps), PGSD only, each step size tuned by the
    # protocol for its H (not written): does PGSD's return rise where S holds over the window?
    **point_mass_window_jobs(5),
    **point_mass_window_jobs(10),
    # brax PPO at Playground's own settings on Playground's envs, the reference of
    # docs/tasks/playground.md: 5 of its training steps (4.9M env steps; Playground's "60M" runs
    # 88.5M, about 7 h a seed on one core here), one seed, scored by its episode return
    **{
        f"playground_ppo_{name}": {
            "command": PGSD
            + ["playground-ppo", "--id", env_id, "--budget", "4915200", "--num-evals", "6"]
            + ["--option", "num_resets_per_eval=1", "--out", f"{OUT}/playground_ppo_{name}"],
            "records": {
                f"playground_ppo_{name}": json_record(f"playground_ppo_{name}/playground_ppo.json")
            },
            "slow": True,
        }
        for name, env_id in PLAYGROUND_IDS
    },
    # brax ARS at brax's defaults (Playground publishes no ARS settings) on the same envs at
    # PPO's budget above (4.9M env steps: 41 epochs of 120,000), three seeds (playground.md)
    **{k: v for name, env_id in PLAYGROUND_IDS for k, v in ars_job(name, env_id).items()},
    # ARS with its step size tuned by pgsd tune's search (2 tuning seeds at half the budget,
    # validated on 5), as PGSD's is, then 3 seeds at PPO's budget (docs/tasks/playground.md)
    **{
        k: v
        for name, env_id in PLAYGROUND_IDS
        for k, v in ars_job(f"tuned_{name}", env_id, "--tune").items()
    },
    # ARS on PointMass with 12 times brax's exploration noise: is the flat return the noise's?
    **ars_job("point_mass_noise", "PointMass", "--option", "exploration_noise_std=0.3"),
    # Reacher-v5 with the residual MLP policy (gym.md): the linear class's best found is just
    # above the threshold (reacher_class), so the same features with a network on top; both
    # methods tuned by the protocol for it (exact with the linear one's grid flags), not written
    "tune_gym_reacher_v5_residual_pgsd": tune_job(
        "configs/gym_reacher_v5.toml",
        "pgsd",
        "tune_gym_reacher_v5_residual_pgsd",
        RESIDUAL,
        write=False,
    ),
    "tune_gym_reacher_v5_residual_exact": tune_job(
        "configs/gym_reacher_v5.toml",
        "exact",
        "tune_gym_reacher_v5_residual_exact",
        (*RESIDUAL, "--factors=-5,-4,-3,-2,-1", "--set", "method.exact.alpha=0.0481941"),
        write=False,
    ),
    "gym_reacher_v5_residual": {
        "command": PGSD
        + ["run", "configs/gym_reacher_v5.toml", *RESIDUAL]
        + ["--out", f"{OUT}/gym_reacher_v5_residual"],
        "extra": tuned(
            ("pgsd", "tune_gym_reacher_v5_residual_pgsd"),
            ("exact", "tune_gym_reacher_v5_residual_exact"),
        ),
        "figures": {"gym_reacher_v5_residual/curves.png": "gym_reacher_v5_residual_curves.png"},
        "records": {"gym_reacher_v5_residual": gym_record("gym_reacher_v5_residual")},
        "needs": ["tune_gym_reacher_v5_residual_pgsd", "tune_gym_reacher_v5_residual_exact"],
        "slow": True,
    },
    # Reacher's first setting (H = 5 and the step sizes tuned for it, configs/gym_reacher_v5.toml
    # before H = 50): what the window's length limited (gym.md)
    "gym_reacher_v5_before": {
        "command": PGSD
        + ["run", "configs/gym_reacher_v5.toml", "--set", "env.H=5"]
        + ["--set", "method.pgsd.alpha=0.0286564", "--set", "method.exact.alpha=0.0481941"]
        + ["--set", "env.score_every=0", "--out", f"{OUT}/gym_reacher_v5_before"],
        "records": {"gym_reacher_v5_before": gym_record("gym_reacher_v5_before")},
        "slow": True,
    },
    # The best controller of Reacher's policy class by a derivative-free search, scored by
    # Gymnasium, beside the learners' final thetas before and now (gym.md)
    "reacher_class": {
        "command": PY
        + ["scripts/reacher_class.py", "--run", f"before={OUT}/gym_reacher_v5_before"]
        + ["--run", f"now={OUT}/gym_reacher_v5", "--out", f"{OUT}/reacher_class"],
        "records": {"reacher_class": json_record("reacher_class/class.json")},
        "needs": ["gym_reacher_v5_before", "gym_reacher_v5"],
        "slow": True,
    },
    # The double pendulum from theta = 0 at the tuned step sizes: what the start is for (gym.md)
    "gym_inverted_double_pendulum_v5_zero": {
        "command": PGSD
        + ["run", "configs/gym_inverted_double_pendulum_v5.toml"]
        + ["--set", "problem.theta0=[[0.0], [0.0], [0.0], [0.0], [0.0], [0.0]]"]
        + ["--set", "env.score_every=0", "--out", f"{OUT}/gym_inverted_double_pendulum_v5_zero"],
        "records": {
            "gym_inverted_double_pendulum_v5_zero": gym_record(
                "gym_inverted_double_pendulum_v5_zero"
            )
        },
        "needs": [
            "tune_gym_inverted_double_pendulum_v5_pgsd",
            "tune_gym_inverted_double_pendulum_v5_exact",
        ],
        "slow": True,
    },
    # The double pendulum's start alone (gym_scores.json's "start": theta0 on the same
    # Gymnasium episodes as the learned policies of the 10-seed run): what learning adds (gym.md)
    "gym_inverted_double_pendulum_v5_start": {
        "command": PGSD
        + ["run", "configs/gym_inverted_double_pendulum_v5.toml", "--methods", "pgsd"]
        + ["--steps", "1000", "--set", "env.score_every=0"]
        + ["--out", f"{OUT}/gym_inverted_double_pendulum_v5_start"],
        "records": {
            "gym_inverted_double_pendulum_v5_start": gym_record(
                "gym_inverted_double_pendulum_v5_start"
            )
        },
        "slow": True,
    },
    # The pendulum as the issue measured it first (H = 10, the cart and the angle weighed, the
    # one push's S, that setting's step sizes): what the defaults changed from (gym.md)
    "gym_inverted_pendulum_v5_before": {
        "command": PGSD
        + ["run", "configs/gym_inverted_pendulum_v5.toml", "--set", "env.H=10"]
        + ["--set", "env.Q=[1.0, 25.0, 0.0, 0.0]", "--set", "problem.S=[[1], [-1], [1], [-1]]"]
        + ["--set", "method.pgsd.alpha=0.0065695", "--set", "method.exact.alpha=1.0"]
        + ["--set", "env.score_every=0", "--out", f"{OUT}/gym_inverted_pendulum_v5_before"],
        "records": {
            "gym_inverted_pendulum_v5_before": gym_record("gym_inverted_pendulum_v5_before")
        },
        "slow": True,
    },
    "mjcf_reacher": mjcf_run_job("mjcf_reacher", "mjcf_reacher"),
    "mjcf_pusher": mjcf_run_job("mjcf_pusher", "mjcf_pusher_native", *NATIVE),
    "tune_mjcf_reacher_pgsd": tune_job(
        "configs/mjcf_reacher.toml", "pgsd", "tune_mjcf_reacher_pgsd"
    ),
    "tune_mjcf_reacher_exact": tune_job(
        "configs/mjcf_reacher.toml", "exact", "tune_mjcf_reacher_exact"
    ),
    **step_sizes_jobs("mjcf_reacher"),
    "tune_mjcf_arm_site_pgsd": tune_job(
        "configs/mjcf_arm_site.toml", "pgsd", "tune_mjcf_arm_site_pgsd"
    ),
    "tune_mjcf_arm_site_exact": tune_job(
        "configs/mjcf_arm_site.toml", "exact", "tune_mjcf_arm_site_exact"
    ),
    "mjcf_arm_site": {
        **mjcf_run_job("mjcf_arm_site", "mjcf_arm_site", seeds=10),
        "needs": ["tune_mjcf_arm_site_pgsd", "tune_mjcf_arm_site_exact"],
    },
    **step_sizes_jobs("mjcf_arm_site"),
    # S against the true Jacobians and Theorem 1's terms on the Reacher (MJX) and the Pusher
    # (native MuJoCo C: its MJX step is slow to compile; the Jacobians by finite differences)
    **{
        f"{model}_compare": {
            "command": PGSD
            + ["compare", f"configs/{model}.toml", "--seeds", "5", "--estimators", "pgsd,exact"]
            + list(extra)
            + ["--out", f"{OUT}/{model}_compare"],
            "records": {f"{model}_compare": compare_record(f"{model}_compare")},
            "slow": True,
        }
        for model, extra in (("mjcf_reacher", ()), ("mjcf_pusher", NATIVE))
    },
    # the MJCF task's defaults on Gymnasium's locomotion models, no config tuned (mjcf.md)
    "mjcf_defaults": {
        "command": PGSD
        + ["sweep", "configs/sweeps/mjcf_defaults.toml", "--quiet", "--out"]
        + [f"{OUT}/mjcf_defaults"],
        "records": {"mjcf_defaults": sweep_record("mjcf_defaults")},
        "slow": True,
    },
    "mjcf_arm_site_compare": {
        "command": PGSD
        + ["compare", "configs/mjcf_arm_site.toml", "--estimators", "pgsd,exact"]
        + ["--out", f"{OUT}/mjcf_arm_site_compare"],
        "records": {"mjcf_arm_site_compare": compare_record("mjcf_arm_site_compare")},
        "slow": True,
    },
    # The Panda-like arm (configs/models/panda.xml), joint and task space, on native MuJoCo C
    # (PGSD needs no Jacobians; the exact gradient's by finite differences of MuJoCo C).
    **tune_jobs("mjcf_panda", "mjcf_panda_site"),
    **step_sizes_jobs("mjcf_panda", "mjcf_panda_site"),
    "mjcf_panda": {
        **mjcf_run_job("mjcf_panda", "mjcf_panda", seeds=10),
        "needs": ["tune_mjcf_panda_pgsd", "tune_mjcf_panda_exact"],
    },
    "mjcf_panda_site": {
        **mjcf_run_job("mjcf_panda_site", "mjcf_panda_site", seeds=10),
        "needs": ["tune_mjcf_panda_site_pgsd", "tune_mjcf_panda_site_exact"],
    },
    "model_error_panda": {
        "command": PGSD
        + ["sweep", "configs/sweeps/model_error_panda.toml", "--quiet", "--out"]
        + [f"{OUT}/model_error_panda"],
        "records": {"model_error_panda": sweep_record("model_error_panda", "scale.body_mass")},
        "slow": True,
    },
    "tune_mjcf_pusher_pgsd": tune_job("configs/mjcf_pusher.toml", "pgsd", "tune_mjcf_pusher_pgsd"),
    "tune_mjcf_pusher_exact": tune_job(  # MJX's forward mode stalls on the Pusher (mjcf.md)
        "configs/mjcf_pusher.toml", "exact", "tune_mjcf_pusher_exact", NATIVE
    ),
    **step_sizes_jobs("mjcf_pusher"),
    "tune_mjcf_ant_pgsd": tune_job("configs/mjcf_ant.toml", "pgsd", "tune_mjcf_ant_pgsd"),
    "tune_mjcf_ant_exact": tune_job("configs/mjcf_ant.toml", "exact", "tune_mjcf_ant_exact"),
    "mjcf_ant": {
        **mjcf_run_job("mjcf_ant", "mjcf_ant", seeds=5),
        "needs": ["tune_mjcf_ant_pgsd", "tune_mjcf_ant_exact"],
    },
    **step_sizes_jobs("mjcf_ant"),
    "tune_mjcf_ant_servo_pgsd": tune_job(
        "configs/mjcf_ant_servo.toml", "pgsd", "tune_mjcf_ant_servo_pgsd"
    ),
    "mjcf_ant_servo": {  # position servos on a floating base: PGSD alone (mjcf.md)
        "command": PGSD
        + ["run", "configs/mjcf_ant_servo.toml", "--seeds", "5", "--methods", "pgsd"]
        + ["--out", f"{OUT}/mjcf_ant_servo"],
        "records": {"mjcf_ant_servo": run_record("mjcf_ant_servo")},
        "needs": ["tune_mjcf_ant_servo_pgsd"],
        "slow": True,
    },
    # Robot descriptions tried as a new user (mjcf.md): each six-line config at the step sizes
    # its own tunes wrote (their costs in the config's comments), 10 seeds
    **tune_jobs("mjcf_servo_arm", "mjcf_manipulator", "mjcf_finger", "mjcf_shadow_hand"),
    **step_sizes_jobs("mjcf_servo_arm"),
    **{
        model: mjcf_run_job(model, model, seeds=10)
        for model in ("mjcf_servo_arm", "mjcf_manipulator", "mjcf_finger", "mjcf_shadow_hand")
    },
    "car": {
        "command": PGSD + ["run", "configs/car.toml", "--out", f"{OUT}/car"],
        "figures": {f"car/fig{i}.png": f"car_fig{i}.png" for i in (7, 8, 9)},
        "records": {"car_run": car_record("car")},
        "slow": True,
    },
    "tune_car_pgsd": tune_job("configs/car.toml", "pgsd", "tune_car_pgsd", NATIVE),
    "tune_car_exact": tune_job("configs/car.toml", "exact", "tune_car_exact", NATIVE),
    **step_sizes_jobs("car"),
    "quadruped": {
        "command": PGSD + ["run", "configs/quadruped.toml", "--out", f"{OUT}/quadruped"],
        "figures": {
            f"quadruped/{n}.png": f"quadruped_{n}.png"
            for n in ("success_rate", "failures_hist", "jumps")
        },
        "records": {"quadruped_run": quadruped_record("quadruped")},
        "slow": True,
    },
    "quadruped_before": {  # 0.2's rule, run from 0.2's checkout (its last commit, f58c50f)
        "command": PGSD + ["run", "configs/quadruped.toml", "--out", f"{OUT}/quadruped_before"],
        "elsewhere": "git worktree add ../pgsd-0.2 f58c50f; cd ../pgsd-0.2; pgsd run "
        "configs/quadruped.toml --out runs/before; copy runs/before to runs/docs/quadruped_before",
        "records": {"quadruped_before": quadruped_record("quadruped_before")},
        "slow": True,
    },
    "quadruped_band": {
        "command": PY + ["scripts/quadruped_band.py", "--out", f"{OUT}/quadruped_band"],
        "figures": {"quadruped_band/band.png": "quadruped_band.png"},
        "records": {"quadruped_band": band_record("quadruped_band")},
    },
    "tune_quadruped_pgsd": tune_job("configs/quadruped.toml", "pgsd", "tune_quadruped_pgsd"),
    "tune_quadruped_exact": tune_job("configs/quadruped.toml", "exact", "tune_quadruped_exact"),
    "tune_quadruped_finite_diff": tune_job(
        "configs/quadruped.toml", "finite_diff", "tune_quadruped_finite_diff"
    ),
    **step_sizes_jobs("quadruped", methods=("pgsd", "exact", "finite_diff")),
    **{f"bench_{s}": bench_job(s) for s in ("arm", "car", "quadruped", "baselines", "policy")},
    "bench_models": bench_job("models"),
    "bench_mjcf": bench_job("mjcf"),  # each shipped MJCF config and the chain in child processes
}


def shown(command) -> str:
    """The command as a reader types it: `pgsd ...` or `python scripts/...`."""
    if command[: len(PGSD)] == PGSD:
        return shlex.join(["pgsd", *command[len(PGSD) :]])
    return shlex.join(["python", *command[1:]])


def run_job(name: str, records_only: bool = False) -> None:
    """Run job ``name``, copy its figures, write its records. ``records_only``: the command ran
    before (its outputs are in place): only the figures and records, without a wall time."""
    job = JOBS[name]
    command = shown(job["command"])
    print(f"[{name}] {command}", flush=True)
    wall = None
    if "elsewhere" in job and not records_only:
        raise SystemExit(
            f"[{name}] runs in another checkout: {job['elsewhere']}; then --records-only"
        )
    if not records_only:
        start = time.perf_counter()
        extra = job["extra"]() if "extra" in job else []
        if extra:
            command = shown(job["command"] + extra)
            print(f"[{name}] {command}", flush=True)
        subprocess.run(job["command"] + extra, cwd=ROOT, check=True)
        wall = round(time.perf_counter() - start, 1)
    for source, target in job.get("figures", {}).items():
        shutil.copyfile(ROOT / OUT / source, ROOT / "docs" / "figures" / target)
        print(f"[{name}] docs/figures/{target}", flush=True)
    for record, make in job.get("records", {}).items():
        values = make()
        ran = values.pop("_command", command)  # an output that says its own command line
        ran = re.sub(r"^__main__\.py\b", "pgsd", ran)  # `python -m pgsd_jax.cli` before 0.3
        measured = values.pop("_measured", None)  # where a run says it was measured
        values.pop("provenance", None)
        if wall is None and (ROOT / "docs" / "results" / f"{record}.json").exists():
            wall = records.read(record)["values"].get("command_wall_s")  # the run's own time
        if wall is not None or "command_wall_s" not in values:
            values["command_wall_s"] = wall
        if records_only:  # say so: the record was written after the run, from its outputs
            measured = {**(measured or {}), "recorded_from_outputs": True}
        path = records.write(record, values, command=ran, measured=measured)
        print(f"[{name}] {path.relative_to(ROOT)}", flush=True)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--only", help=f"comma-separated jobs: {', '.join(JOBS)}")
    p.add_argument("--slow", action="store_true", help="also run the slow jobs")
    p.add_argument("--list", action="store_true", help="print the jobs and exit")
    p.add_argument(
        "--records-only",
        action="store_true",
        help="the commands ran before: copy their figures and write their records only",
    )
    args = p.parse_args(argv)
    if args.only:
        names = [n.strip() for n in args.only.split(",") if n.strip()]
        unknown = sorted(set(names) - set(JOBS))
        if unknown:
            p.error(f"--only: unknown job(s) {unknown}; expected some of {list(JOBS)}")
    else:
        names = [n for n, job in JOBS.items() if args.slow or not job.get("slow")]
    for name in names:
        if args.list:
            job = JOBS[name]
            slow = " (slow)" if job.get("slow") else ""
            print(f"[{name}]{slow} {shown(job['command'])} -> {', '.join(job.get('records', {}))}")
            continue
        run_job(name, args.records_only)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Worked example: your own system as a task, run by the `pgsd` commands from a config.

    python examples/own_task.py [--seeds 4] [--steps 2000] [--out DIR]

A task is a module with a frozen ``Config`` dataclass (the config's ``[env]`` table, a
docstring per field) and ``build(config) -> Problem``; this file is one. The system: a damped
mass that should follow sin(t / 20),

    s = (position, velocity),  u = (force,),
    s' = (s0 + 0.05 s1,  damping * s1 + 0.05 (u + w)),   w ~ N(0, noise_std^2),

with features phi = (s0 - sin(t / 20), s1, cos(t / 20)) for u = theta^T phi, the cost
1/2 (s0 - sin(t / 20))^2 + 1/2 0.01 u^2 per step, H = 5, and S = [[1], [1]]: the force raises
both the position and the velocity. theta0 is a weak proportional controller.

The example registers this module as the task "mass" (``pgsd_jax.envs.register``), writes a
config naming it (``task = "mass"``, an ``[env]`` table of this Config), and runs
``pgsd run`` on it (``pgsd_jax.cli.main``) with PGSD. Any command that takes a config works the
same way once the task is registered in the process (``pgsd tune``, ``pgsd compare``, ...).
What it shows: on every seed the learned theta has a lower evaluation cost (one 500-step pass
from the start, the same evaluation seeds) than theta0's. ``pgsd run`` writes results.npz,
meta.json (with provenance) and curves.png into DIR; tests/test_examples.py runs
it with 2 seeds x 500 steps and checks that claim (measured there: 0.71 -> 0.005).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from pgsd_jax import Task, cli, costs, envs, files, make_problem


@dataclasses.dataclass(frozen=True)
class Config:
    """The [env] table of a config naming the task "mass"."""

    damping: float = 0.98
    """Velocity kept per step."""
    noise_std: float = 0.1
    """Standard deviation of the noise on the force."""
    period: int = 500
    """Steps of one evaluation pass (``pgsd run`` reads a task's ``period``)."""


def build(cfg: Config):
    """The damped mass as a Problem: n = 2 states, m = 1 control, k = 3 features."""

    def reference(params, t):
        return jnp.stack([jnp.sin(t / 20), 0.0])

    def step(params, x, u):
        return jnp.stack([x[0] + 0.05 * x[1], params["damping"] * x[1] + 0.05 * u[0]])

    def features(params, s, t):
        return jnp.stack([s[0] - jnp.sin(t / 20), s[1], jnp.cos(t / 20)])

    task = Task(
        "mass",
        n=2,
        m=1,
        k=3,
        init=lambda params, key: jnp.zeros(2),
        step=step,
        observe=lambda params, x, t: x,
        reference=reference,
        features=features,
    )
    return make_problem(
        task,
        costs.quadratic(),
        H=5,
        params={"damping": jnp.asarray(cfg.damping)},
        cost_params={"Q": jnp.array([1.0, 0.0]), "R": jnp.array([0.01])},
        S=[[1.0], [1.0]],
        theta0=[[-0.5], [0.0], [0.0]],
        noise_std=cfg.noise_std,
    )


CONFIG = """\
# The damped mass of examples/own_task.py: a task registered by the script that runs it.
task = "mass"
seeds = {seeds}
steps = {steps}
methods = ["pgsd"]

[env]
damping = 0.98
noise_std = 0.1

[method.pgsd]
alpha = 0.5
"""


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=4)
    p.add_argument("--steps", type=int, default=2000, help="simulator steps (a multiple of 5)")
    p.add_argument("--out", default="runs/own_task")
    args = p.parse_args(argv)
    if "mass" not in envs.names():
        envs.register("mass", sys.modules[__name__])  # this module: Config and build
    out = Path(args.out)
    path = out / "mass.toml"
    files.write_atomic(path, CONFIG.format(seeds=args.seeds, steps=args.steps).encode())
    rc = cli.main(["run", str(path), "--out", str(out), "--quiet"])
    if rc:
        return rc
    results = files.load_npz(out / "results.npz")
    pd, learned = results["pd_eval_cost"], results["pgsd_eval_cost"]
    print(
        f"pgsd: evaluation cost {np.mean(learned):.4g} against theta0's {np.mean(pd):.4g}, "
        f"lower on {int(np.sum(learned < pd))} of {len(pd)} seeds"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""brax: the tasks as brax Envs (``env``), the PGSD policy class for brax's trainers
(``networks``), brax's APG, PPO and ARS trainers run on a task and scored by the learner's
evaluation (``train``), and brax PPO on a MuJoCo Playground env as Playground trains and scores
it (``playground``), brax ARS beside it (``playground_ars``). brax is the optional ``[peers]``
extra: importing this package imports no brax module; brax is imported on first use
(``compat``), as is the shim its trainers need on jax 0.10 (:func:`brax_jax_compat`).
"""

from pgsd_jax.interop.brax.compat import brax_envs, brax_jax_compat, brax_training
from pgsd_jax.interop.brax.env import OBSERVATIONS, env_class, eval_env, make_env, wrap_fn
from pgsd_jax.interop.brax.networks import (
    PPO_POLICIES,
    linear_apg_networks,
    linear_ars_network,
    linear_ppo_networks,
    ppo_networks,
)
from pgsd_jax.interop.brax.playground import (
    PlaygroundRun,
    Schedule,
    run_playground_ppo,
    schedule,
    train_settings,
)
from pgsd_jax.interop.brax.playground_ars import (
    ArsSchedule,
    ars_schedule,
    ars_settings,
    run_playground_ars,
)
from pgsd_jax.interop.brax.train import (
    TrainerRun,
    ars_epoch_steps,
    ars_evaluations,
    run_apg,
    run_ars,
    run_ppo,
    start_cost,
)

__all__ = [
    "ArsSchedule",
    "OBSERVATIONS",
    "PPO_POLICIES",
    "PlaygroundRun",
    "Schedule",
    "TrainerRun",
    "ars_epoch_steps",
    "ars_evaluations",
    "ars_schedule",
    "ars_settings",
    "brax_envs",
    "brax_jax_compat",
    "brax_training",
    "env_class",
    "eval_env",
    "linear_apg_networks",
    "linear_ars_network",
    "linear_ppo_networks",
    "make_env",
    "ppo_networks",
    "run_apg",
    "run_ars",
    "run_playground_ars",
    "run_playground_ppo",
    "run_ppo",
    "schedule",
    "start_cost",
    "train_settings",
    "wrap_fn",
]

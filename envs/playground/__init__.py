"""MuJoCo Playground's DeepMind Control Suite tasks as episodic pgsd tasks (``task =
"playground"``, :mod:`envs.playground.task`), on Playground's own reset and step (MJX on
``impl = "jax"``, differentiable), scored by Playground's own episode return
(:mod:`envs.playground.score`). Playground is the optional ``[benchmarks]`` extra
(:mod:`envs.playground.load`). See docs/tasks/playground.md.
"""

from pgsd_jax.envs.playground.load import load_env, ppo_config
from pgsd_jax.envs.playground.score import benchmark_scores
from pgsd_jax.envs.playground.task import SPECS, Config, Spec, add_spec, build

__all__ = [
    "SPECS",
    "Config",
    "Spec",
    "add_spec",
    "benchmark_scores",
    "build",
    "load_env",
    "ppo_config",
]

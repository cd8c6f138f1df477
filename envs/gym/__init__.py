"""Gymnasium's MuJoCo tasks as episodic pgsd tasks on their MJX twins, scored by Gymnasium:
``task = "gym_reacher"`` (Reacher-v5, :mod:`envs.gym.reacher`), ``task =
"gym_inverted_pendulum"`` (InvertedPendulum-v5, :mod:`envs.gym.pendulum`) and ``task =
"gym_inverted_double_pendulum"`` (InvertedDoublePendulum-v5, :mod:`envs.gym.double_pendulum`).
Each is built from Gymnasium's own MJCF asset with its frame skip, control range, reset
distribution and episode length (:mod:`envs.gym.common`); after learning, ``pgsd run`` scores
every method's final policy in ``gymnasium.make(id)`` (:mod:`envs.gym.score`). See
docs/tasks/gym.md.
"""

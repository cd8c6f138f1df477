"""The online learner (one jitted ``lax.scan``, vmapped over seeds), LQR and the non-learning
controllers."""

from pgsd_jax.learning.learn import (
    Learner,
    LearnState,
    Result,
    finish,
    init_state,
    make_learner,
    update,
)

__all__ = ["LearnState", "Learner", "Result", "finish", "init_state", "make_learner", "update"]

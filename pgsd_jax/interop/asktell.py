"""An ask/tell loop around the trace API, for control loops that are not written in JAX.

    agent = AskTell(updater, theta0, features, H=5, reference=reference)
    s = system.reset()
    for t in range(T):
        u = agent.act(s, t)        # u = theta^T phi(s, t) (or the updater's policy); logs s_t,
                                   # phi_t, u_t, s*_t
        s = system.step(u + w_t)   # the system adds what it adds (noise, delays, ...)
        agent.observe(s)           # logs s_{t+1}; every H-th call updates theta (PGSD)

Window j holds steps jH .. jH+H; its last state is the next window's first, exactly as in the
jitted learner (:mod:`pgsd_jax.learning.learn`), so the same system with the same noise gives the
same
parameters (``tests/test_asktell.py`` checks this on the linear system). ``reset()`` starts a
new episode and drops a partial window.

:func:`learner_noise` draws the control noise the jitted learner would see for one seed (its
key schedule: ``k_init, k_run = split(key)``, then per update ``key, k_roll, _ = split(key, 3)``
and ``sample_noise(k_roll)``), so a loop outside JAX can be fed the very same noise.
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import jax
import numpy as np

from pgsd_jax._checks import check_positive
from pgsd_jax.core.problem import Problem
from pgsd_jax.interop.trace_api import TraceUpdater, Update
from pgsd_jax.learning.learn import noise_schedule


@functools.partial(jax.jit, static_argnums=2)
def learner_noise(problem: Problem, key, n_updates: int):
    """(k_init, w): the start-state key and the control noise (n_updates, H, m) that
    ``make_learner(...).run(key, problem)`` draws for a zero-sigma estimator such as PGSD."""
    return noise_schedule(problem, key, n_updates)


class AskTell:
    """PGSD through act/observe calls. theta lives here and changes every H observations.

    updater: a :class:`~pgsd_jax.interop.trace_api.TraceUpdater`; theta0: (k, m), or a pytree
    of the updater's policy; features(s, t) -> (k,) (any callable, NumPy or JAX); H: steps per
    update; reference(t) -> (n,) the desired state (default: none, the cost sees s itself).
    """

    def __init__(
        self,
        updater: TraceUpdater,
        theta0,
        features: Callable,
        H: int,
        reference: Callable | None = None,
    ):

        check_positive("H", H, integer=True)
        self.updater, self.features, self.reference, self.H = updater, features, reference, H
        self.theta0 = updater.check_theta(theta0)
        self.k = self._k(self.theta0)
        self._apply = None if updater.policy is None else jax.jit(updater.policy.apply)
        self.restart()

    def _k(self, theta0) -> int | None:
        """k from theta0 (linear policy), else None: fixed by the first features seen."""
        return theta0.shape[0] if self.updater.policy is None else None

    def _features(self, s, t) -> np.ndarray:
        phi = np.asarray(self.features(s, t), np.float64).reshape(-1)
        if self.k is None:
            self.k = phi.shape[0]
        return self._row("features", phi, self.k, t)

    def _control(self, phi) -> np.ndarray:
        if self._apply is None:
            return phi @ np.asarray(self.theta, np.float64)
        u = np.asarray(self._apply(self.theta, phi.astype(np.float32)), np.float64)
        if u.shape != (self.updater.m,):
            raise ValueError(
                f"policy: expected apply(theta, phi) of shape ({self.updater.m},), got {u.shape}"
            )
        return u

    def restart(self, theta0=None) -> None:
        """Start learning afresh (a new seed) from theta0 (default: the one given at creation),
        with a new optimiser state and an empty window; compiled functions are kept."""
        if theta0 is not None:
            self.theta0 = self.updater.check_theta(theta0)
            self.k = self._k(self.theta0)
        self.theta = self.theta0
        self.opt_state = self.updater.init(self.theta)
        self.updates = 0
        self.last: Update | None = None
        self.reset()

    @classmethod
    def from_problem(cls, problem: Problem, optimizer, theta0=None) -> AskTell:
        """An agent with a Problem's S, cost, mask, H, features and reference (jitted)."""
        updater = TraceUpdater(
            problem.S,
            optimizer,
            cost=problem.cost,
            cost_params=problem.cost_params,
            mask=problem.mask,
            policy=problem.policy,
        )
        theta0 = problem.theta0 if theta0 is None else theta0
        task, params = problem.task, problem.params
        features = jax.jit(lambda s, t: task.features(params, s, t))
        reference = jax.jit(lambda t: task.reference(params, t))
        return cls(updater, theta0, features, problem.H, reference)

    def reset(self) -> None:
        """Start a new episode: drop the partial window; the next act starts a window and
        the control before it counts as zero."""
        self._s, self._u, self._phi, self._ref = [], [], [], []
        self._t0 = None
        self._u_prev = np.zeros(self.updater.m)
        self._waiting = False  # True between act and observe

    def _row(self, name, value, width, t):
        a = np.asarray(value, np.float64).reshape(-1)
        if a.shape != (width,):
            raise ValueError(f"{name}: expected shape ({width},) at step {t}, got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name}: non-finite value at step {t}: {a.tolist()}")
        return a

    def policy(self, s, t: int) -> np.ndarray:
        """u = theta^T phi(s, t), (m,), without logging anything (to evaluate theta)."""
        s = self._row("s", s, self.updater.n, t)
        return self._control(self._features(s, t))

    def act(self, s, t: int) -> np.ndarray:
        """The control u_t = theta^T phi(s, t), (m,). s: (n,) the state at step t."""
        if self._waiting:
            raise ValueError(f"act at step {t}: observe the state after the last act first")
        t = int(t)
        s = self._row("s", s, self.updater.n, t)
        if self._t0 is None:  # a fresh window starts here
            self._t0, self._s = t, [s]
        else:
            expected = self._t0 + len(self._u)
            if t != expected:
                raise ValueError(
                    f"act: expected step {expected} (one after the last), got {t}; "
                    "call reset() to start a new episode"
                )
            if not np.array_equal(s, self._s[-1]):
                raise ValueError(
                    f"act at step {t}: s differs from the state given to observe; "
                    "call reset() to start a new episode"
                )
        phi = self._features(s, t)
        u = self._control(phi)
        ref = (
            None
            if self.reference is None
            else self._row("reference", self.reference(t), self.updater.n, t)
        )
        self._phi.append(phi)
        self._u.append(u)
        self._ref.append(ref)
        self._waiting = True
        return u

    def observe(self, s_next) -> Update | None:
        """Log the state after the last act, (n,). Every H-th call runs one PGSD update and
        returns its :class:`~pgsd_jax.interop.trace_api.Update` (None otherwise)."""
        if not self._waiting:
            raise ValueError("observe: call act first (observe logs the state after a control)")
        t = self._t0 + len(self._u)
        self._s.append(self._row("s_next", s_next, self.updater.n, t))
        self._waiting = False
        if len(self._u) < self.H:
            return None
        refs = None
        if self.reference is not None:
            refs = np.stack(
                self._ref + [self._row("reference", self.reference(t), self.updater.n, t)]
            )
        window = (np.stack(self._s), np.stack(self._u), np.stack(self._phi), refs)
        t0, u_prev, s_last, u_last = self._t0, self._u_prev, self._s[-1], self._u[-1]
        self._s, self._u, self._phi, self._ref, self._t0 = [s_last], [], [], [], t
        self._u_prev = u_last
        out = self.updater.update(self.theta, self.opt_state, *window, t0=t0, u_prev=u_prev)
        self.theta, self.opt_state, self.last = out.theta, out.opt_state, out
        self.updates += 1
        return out

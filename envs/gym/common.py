"""What Gymnasium's MuJoCo tasks share as pgsd tasks: the ``[env]`` fields, the model read from
Gymnasium's own MJCF asset (``PKG:REL``, :func:`pgsd_jax.envs.mjcf.load_mujoco`), its MJX twin
stepped ``frame_skip`` times per control with the control clipped to the actuators' ctrlrange
(as MuJoCo C clamps it in ``env.step``), or MuJoCo C itself (``backend = "native"``, the
default here), and the Gymnasium id's checks.

    x = (qpos (nq,), qvel (nv,))      the whole model's state, as Gymnasium's ``set_state``
    x' = mj_step^frame_skip(x, ctrl = clip(u, ctrlrange))

Gymnasium is an optional dependency: it is imported where an id is checked or a policy scored
(:mod:`pgsd_jax.envs.gym.score`), never at import.

The balancing tasks (the pendulums, :class:`BalanceConfig`, :func:`balance_problem`) share
their surrogate: 1/2 s^T diag(Q) s + 1/2 R u^2 on the state s = (qpos, qvel), reference 0,
features s, a termination with its ``dead_cost``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import io
from typing import ClassVar

import jax.numpy as jnp
import numpy as np

from pgsd_jax._checks import check_positive, float_dtype
from pgsd_jax.core import costs
from pgsd_jax.core.problem import Episode, Problem, Task, make_problem
from pgsd_jax.envs import _mjx
from pgsd_jax.envs.mjcf.model import ctrl_range, load_mujoco
from pgsd_jax.interop.native import native_jacobians, native_step

BACKENDS = ("native", "mjx")


def gymnasium():
    """The ``gymnasium`` module (optional dependency: imported on use; its MuJoCo envs print
    nothing we want on the CLI's stdout). ValueError saying how to install it otherwise."""
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            # deferred import: gymnasium is an optional dependency (the [peers] extra)
            import gymnasium as gym
    except ImportError:
        raise ValueError(
            "env.id: Gymnasium is not installed; pip install -e '.[peers]' (or '.[dev]')"
        ) from None
    return gym


@dataclasses.dataclass(frozen=True)
class Config:
    """The [env] fields every Gymnasium task has (each task's Config adds its own)."""

    DEFAULT_ID: ClassVar[str] = ""
    DEFAULT_XML: ClassVar[str] = ""
    PATH_FIELDS: ClassVar[tuple[str, ...]] = ("xml",)

    id: str = ""
    """The Gymnasium id whose policy is scored (empty: the task's own, e.g. 'Reacher-v5')."""
    xml: str = ""
    """The MJCF (PKG:REL or a path; empty: Gymnasium's own asset for the task)."""
    frame_skip: int = 2
    """MuJoCo steps per control step (Gymnasium's frame_skip)."""
    episode_length: int = 50
    """Control steps per episode (Gymnasium's max_episode_steps)."""
    H: int = 5
    """Horizon: control steps per update (windows never cross an episode)."""
    noise_std: float = 0.0
    """Standard deviation of the Gaussian noise on each control (ctrl units)."""
    score_episodes: int = 100
    """Episodes per seed in which ``pgsd run`` scores each method's final policy in
    ``gymnasium.make(id)`` (0: no scoring)."""
    score_every: int = 2000
    """Learner steps between the points at which ``pgsd run`` also scores the parameters of
    the learning curve in Gymnasium, for each seed's steps to the threshold
    (:mod:`pgsd_jax.envs.gym.score`; a multiple of H; 0: none)."""
    score_every_episodes: int = 10
    """Episodes per seed at each of those points."""
    backend: str = "native"
    """Physics of the learner: 'native' (MuJoCo C through a callback, as Gymnasium steps it;
    the exact gradient's Jacobians by finite differences of MuJoCo C) or 'mjx' (MuJoCo MJX,
    differentiable by forward mode; its RK4 step compiles for minutes on 2 CPU cores)."""

    @property
    def eval_steps(self) -> int:
        """Steps of ``pgsd run``'s evaluation pass (no resets, no termination): one episode."""
        return self.episode_length

    def __post_init__(self):
        object.__setattr__(self, "id", self.id or self.DEFAULT_ID)
        object.__setattr__(self, "xml", self.xml or self.DEFAULT_XML)
        if not isinstance(self.id, str) or not self.id:
            raise ValueError(f"env.id: expected a Gymnasium id, got {self.id!r}")
        check_positive("env.frame_skip", self.frame_skip, integer=True)
        check_positive("env.episode_length", self.episode_length, integer=True)
        check_positive("env.H", self.H, integer=True)
        if not self.noise_std >= 0:
            raise ValueError(f"env.noise_std: expected >= 0, got {self.noise_std}")
        if isinstance(self.score_episodes, bool) or not (
            isinstance(self.score_episodes, int) and self.score_episodes >= 0
        ):
            raise ValueError(
                f"env.score_episodes: expected an integer >= 0, got {self.score_episodes!r}"
            )
        for name in ("score_every", "score_every_episodes"):
            value = getattr(self, name)
            if isinstance(value, bool) or not (isinstance(value, int) and value >= 0):
                raise ValueError(f"env.{name}: expected an integer >= 0, got {value!r}")
        if self.score_every % self.H:
            raise ValueError(
                f"env.score_every: expected a multiple of env.H = {self.H} (a point ends an"
                f" update), got {self.score_every}"
            )
        if self.backend not in BACKENDS:
            raise ValueError(f"env.backend: expected one of {BACKENDS}, got {self.backend!r}")
        check_id(self.id)


@dataclasses.dataclass(frozen=True)
class BalanceConfig(Config):
    """The [env] fields of a balancing task's quadratic surrogate (each task's Config gives
    ``STATE``, the names of s's entries, and its own defaults)."""

    STATE: ClassVar[tuple[str, ...]] = ()

    Q: tuple[float, ...] = ()
    """Diagonal of the state cost's weights (one per entry of ``STATE``)."""
    R: float = 0.0
    """Weight of 1/2 u^2."""
    dead_cost: float = 1.0
    """The one-step cost logged for each masked step after a termination (no gradient)."""

    def __post_init__(self):
        super().__post_init__()
        n = len(self.STATE)
        if len(self.Q) != n or not all(q >= 0 for q in self.Q):
            raise ValueError(
                f"env.Q: expected {n} weights >= 0 ({', '.join(self.STATE)}), got {self.Q}"
            )
        for name in ("R", "dead_cost"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"env.{name}: expected >= 0, got {getattr(self, name)}")


def check_model(mj_model, name: str, nq: int, nv: int, nu: int) -> None:
    """ValueError ``env.xml`` unless the model has the task's sizes (``name``: its Gymnasium
    model, for the message)."""
    got = (mj_model.nq, mj_model.nv, mj_model.nu)
    if got != (nq, nv, nu):
        raise ValueError(
            f"env.xml: expected {name}'s model (nq = {nq}, nv = {nv}, nu = {nu}), got nq = "
            f"{got[0]}, nv = {got[1]}, nu = {got[2]}"
        )


def balance_task(name: str, n: int, init, terminated, step, length: int, dead_cost: float) -> Task:
    """A balancing Task over x = (qpos, qvel): s = (qpos, qvel) (n,), reference 0, features s,
    one control; ``init(params, key) -> x`` the reset, ``terminated(params, s)`` the
    termination of an episode of ``length`` steps (masked steps logged at ``dead_cost``)."""

    def observe(params, x, t):
        return jnp.concatenate(x)

    def reference(params, t):
        return jnp.zeros(n, params.qpos0.dtype)

    def features(params, s, t):
        return s

    task = Task(name, n, 1, n, init, step, observe, reference, features)
    return task._replace(episode=Episode(length, terminated, dead_cost))


def balance_problem(cfg: BalanceConfig, task: Task, params, S) -> Problem:
    """A balancing task's Problem: ``task`` with its MuJoCo physics' Jacobians (already in
    ``task``), the quadratic surrogate of ``cfg.Q``, ``cfg.R`` (module docstring), H, S and the
    control noise of ``cfg``."""
    f = float_dtype()
    return make_problem(
        task,
        costs.quadratic(),
        H=cfg.H,
        params=params,
        cost_params={"Q": jnp.asarray(cfg.Q, f), "R": jnp.asarray([cfg.R], f)},
        S=S,
        noise_std=cfg.noise_std,
        diverge_cost=1e3,
    )


def check_id(env_id: str) -> None:
    """ValueError ``env.id`` for an id Gymnasium does not know (a registry look-up; nothing is
    made)."""
    gym = gymnasium()
    try:
        gym.spec(env_id)
    except gym.error.Error as err:
        raise ValueError(f"env.id: unknown Gymnasium id {env_id!r} ({err})") from None


def threshold(env_id: str) -> float | None:
    """Gymnasium's registered ``reward_threshold`` of the id (None where it has none)."""
    return gymnasium().spec(env_id).reward_threshold


def load(cfg: Config):
    """(mj_model, MJX model, blank MJX data) of ``cfg.xml``, sensors left out (none is read);
    the MJX pair is (None, None) on ``backend = "native"``."""
    mj_model = load_mujoco(cfg.xml, sensors=False)
    if cfg.backend == "native":
        return mj_model, None, None
    m = _mjx.mjx()
    model = m.put_model(mj_model)
    return mj_model, model, m.make_data(model)


def physics(cfg: Config, mj_model):
    """(step(params, x, u) -> x, jacobians or None) of the task's backend (module docstring):
    MJX, differentiated by forward mode; or MuJoCo C, ``frame_skip`` substeps per control in
    one callback (MuJoCo clamps ctrl to ctrlrange itself) with finite-difference Jacobians
    (:mod:`pgsd_jax.interop.native`). One pair per (xml, frame_skip, backend)."""
    if cfg.backend == "mjx":
        return make_step(cfg.frame_skip, mj_model), None
    return _native(cfg.xml, cfg.frame_skip)


@functools.cache
def _native(xml: str, frame_skip: int):
    mj_model = load_mujoco(xml, sensors=False)
    native = native_step(mj_model, substeps=frame_skip, name=xml)
    native_jac = native_jacobians(mj_model, substeps=frame_skip, name=xml)

    def step(params, x, u):
        return native(x, u)

    def jacobians(params, x, u):
        return native_jac(x, u)

    return step, jacobians


def make_step(frame_skip: int, mj_model):
    """step(params, x, u) -> x: ``frame_skip`` MJX steps at ctrl = clip(u, ctrlrange), from
    x = (qpos, qvel); params.model, params.data0 the MJX model and blank data. One function
    per (frame_skip, ctrlrange), so that builds alike share compiled programs."""
    low, high = ctrl_range(mj_model)
    return _make_step(frame_skip, tuple(low.tolist()), tuple(high.tolist()))


@functools.cache
def _make_step(frame_skip: int, low: tuple, high: tuple):
    low, high = np.asarray(low), np.asarray(high)

    def step(params, x, u):
        data = params.data0.replace(qpos=x[0], qvel=x[1], ctrl=jnp.clip(u, low, high))
        for _ in range(frame_skip):
            data = _mjx.mjx().step(params.model, data)
        return data.qpos, data.qvel

    return step

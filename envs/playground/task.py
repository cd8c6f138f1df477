"""A MuJoCo Playground control-suite environment as an episodic pgsd task (``task =
"playground"``, ``env.id = "CartpoleBalance"``, ``"PointMass"`` or ``"ReacherEasy"``), on
Playground's own reset and step (MJX, ``impl = "jax"``), scored by Playground's own episode
return (:mod:`pgsd_jax.envs.playground.score`).

    x  = (qpos (nq,), qvel (nv,), qacc_warmstart (nv,), *carried)   MuJoCo's physics state
         (and the Data fields the id's spec carries, ReacherEasy's target): with the
         solver's warm start kept, a step from x is bit for bit Playground's own step from the
         MJX data it holds (the constraint solver runs one iteration on these models)
    x' = env.step(State(data(x)), clip(u, ctrlrange))     Playground's step (its action
         repeat, its reward computed and dropped)
    x0 = env.reset(key)                                   Playground's reset distribution,
         one fresh key per episode; episodes of Playground's 1000 control steps

Playground's rewards are products of ``tolerance`` terms in [0, 1] (a Gaussian or quadratic
bump around the goal). The learner's cost is a quadratic surrogate on the state s (the
:class:`Spec` of the id; reference 0, features s, u = theta^T s; ReacherEasy's spec weighs a
residual of s instead and gives its own features, below):

    cost = 1/2 s^T diag(Q) s + 1/2 R |u|^2

``CartpoleBalance`` (s = cart x, pole angle, their rates; one motor on the cart, ctrl_dt 10
ms): Q gives each entry a cost of 1/2 at its limit, as :mod:`pgsd_jax.envs.gym.pendulum` does:
the slider's end (1.8 m), the learner's fall angle (0.5 rad, below), 1 m/s and 1 rad/s, so Q =
(1/1.8^2, 1/0.5^2, 1, 1), R = 0. (The second-order expansion of 1 - reward at the goal, Q =
(0.576, 0.5, 0, 0.092), R = 0.4, is the reward's own curvature and its LQR gain scores 999.8,
but it weighs the angle no more than the cart's offset: PGSD's angle gain then stayed near 0.3
where that LQR's is 6.7, and it scored 277-330, below theta = 0's 696; measured with 5 seeds
and 20,000 steps at step sizes 0.001-0.5 and two S, H pairs, ``pgsd run
configs/playground_cartpole_balance.toml --set env.Q=[0.576,0.5,0,0.092] --set env.R=0.4``.)
S = -1 on every entry over a 1 s
window (H = 100 steps), for the reason :mod:`pgsd_jax.envs.gym.pendulum` gives for the same
cart-pole (slider along +x, hinge about +y, positive gear): the closed loop answers a push by
driving the cart back under the pole. Playground's episode never ends early, but the learner's
does where the pole is past FALL_ANGLE = 0.5 rad (29 degrees: the cart's 10 N, 9 m/s^2 on
its 1.1 kg, holds a pole up to atan(9 / 9.81) = 42 degrees; past that the pole only spins,
the angle's gradient points nowhere and the spinning pole drove the MJX state to NaN within
a few hundred steps when the learner kept stepping it): its next window starts a fresh
episode, the masked steps logged at ``dead_cost``.

``PointMass`` (s = x, y, their rates; two motors on tendons t1 = x, t2 = y, gear 0.1, ctrl_dt
20 ms): Playground's reward is 1 within the target's radius (1.5 cm) and its Gaussian tail
falls to 0.1 within another 1.5 cm, so away from the target it has no gradient at all; the
surrogate is the distance: Q = (1, 1, 0, 0) on (x, y), R = 0 by default. S is the structural
sign of each motor on its own coordinate (tendon coefficient 1, gear +0.1: a positive control
moves the mass towards +x, resp. +y, and speeds it so): [[1, 0], [0, 1], [1, 0], [0, 1]]; H =
25 steps (0.5 s, longer than the mass's 0.3 s velocity time constant under its joint damping).

``ReacherEasy`` (a planar two-link arm, motors of gear 0.05 on the shoulder and the wrist,
ctrl_dt 20 ms, 4 substeps of 5 ms; the target a mocap body that reset places at radius U(0.05,
0.2) m and angle U(0, 2 pi), a fresh one per episode): Playground's reward is tolerance(|target
- finger|, (0, 0.06)) with no margin, 1 within 6 cm (the target's 5 cm plus the finger's 1 cm)
and 0 elsewhere: no gradient anywhere. The target varies per episode, so x carries the Data
field it lives in (``carry = ("mocap_pos",)``: reset sets it, the step keeps it) and

    s   = (q1, q2, dq1, dq2, p_x, p_y)       the joint angles, their rates, the target p
    f(q) = b + l1 (cos q1, sin q1) + l2 (cos(q1 + q2), sin(q1 + q2))   the fingertip, l1 = l2 =
          0.12 m and the shoulder's b read off Playground's model (``constants``)
    cost = 1/2 r^T diag(Q) r + 1/2 R |u|^2,  r = (f(q) - p, dq),  Q = (1, 1, 0, 0), R = 0
    phi  = (J(q)^T (p - f(q)) / (l1 + l2)^2, v dq),  J = d f / d q,  v = REACHER_V = 0.1 s/rad
    S    = [[1, 0], [0, 1], [1, 0], [0, 1], [0, 0], [0, 0]],  H = 25 steps (0.5 s)

The cost is the squared fingertip-to-target distance (Gymnasium's Reacher weighs the distance
itself and |a|^2; the square is smooth at the target, and R = 0 because Playground's reward
does not count the action, which is clipped to [-1, 1] anyway). Why the error is not a state
entry with its own S row: how a motor moves the world-frame vector f - p depends on the arm's
configuration (d f / d u is J times a positive gain), so no constant sign fits it. On the joint
angles the sign is constant, and grad_q cost = J^T (f - p): through S, PGSD's step 2 becomes the
Jacobian-transpose direction. S is then the paper's rule for its arm: each motor (gear +0.05
about its joint's +z) turns its own joint forward, angle and rate; the coupling through the
mass matrix (off-diagonal 4.6e-4 kg m^2 against 1.5e-3 and 1.9e-4 at q2 = 0) is left out, as the
rule leaves it; no control moves the target (rows 0). The features make a good controller
linear: u = theta^T phi with theta = (K I; -D I) is the Jacobian-transpose PD law; the scales
keep both blocks near 0.1-1 (|J^T e| <= (l1 + l2) |e|), so one step size serves them. H = 0.5 s
is longer than the arm's velocity time constant (inertia about 1.5e-3 kg m^2 over the joint
damping 0.01: 0.15 s). Playground's reward measures the finger where the step's last
kinematics put it (one 5 ms substep before the step's end); the learner's f(q) is at the
step's end.

Another id: :func:`add_spec` (its state from (qpos, qvel, *carried), Q, R, S, H, why, and
optionally constants, a residual and features); ``pgsd suggest-s`` ranks S candidates on it
as on any task.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pgsd_jax._checks import check_positive, float_dtype
from pgsd_jax.core import costs
from pgsd_jax.core.problem import Episode, Problem, Task, make_problem
from pgsd_jax.envs import _mjx
from pgsd_jax.envs.mjcf.model import ctrl_range
from pgsd_jax.envs.playground import load


class Spec(NamedTuple):
    """What the learner needs of one Playground id (module docstring).

    state: names of s's entries (n,); observe(qpos, qvel, *carried) -> s (n,), zero at the
    goal unless a residual says where the goal is; Q: default diagonal weights of the cost's
    terms (n, or the residual's r); R: default control weight; S: (n, m) signs; H: default
    horizon; why: one line on where S comes from; fallen(s) -> () bool or None: where the
    *learner's* episode ends early (a state no policy of the class recovers from, after which
    its windows teach nothing); Playground's scoring episodes always run their full length.

    The optional rest, for a task whose goal varies per episode or whose good controller is
    not linear in s (ReacherEasy):

    carry: names of MJX Data fields, beyond qpos, qvel and qacc_warmstart, that the physics
      state x holds and ``observe`` receives after qvel (what reset draws and the step
      keeps: ReacherEasy's target, ``mocap_pos``); constants(env) -> pytree: numbers read
      once off Playground's env (link lengths), passed to ``residual`` and ``features`` as c;
    residual(c, s) -> r: the cost's terms, 1/2 r^T diag(Q) r (None: r = s); terms: their
      names; features(c, s) -> phi (k,): the policy's features (None: phi = s)."""

    state: tuple[str, ...]
    observe: Callable
    Q: tuple[float, ...]
    R: float
    S: tuple
    H: int
    why: str
    fallen: Callable | None = None
    carry: tuple[str, ...] = ()
    constants: Callable | None = None
    residual: Callable | None = None
    terms: tuple[str, ...] = ()
    features: Callable | None = None

    @property
    def cost_terms(self) -> tuple[str, ...]:
        """Names of the entries Q weighs: ``terms`` with a residual, else ``state``."""
        return self.terms if self.residual is not None else self.state


def _qpos_qvel(qpos, qvel):
    return jnp.concatenate([qpos, qvel])


FALL_ANGLE = 0.5  # rad: the cart-pole's learner episode ends here (module docstring)

REACHER_V = 0.1  # s/rad: ReacherEasy's velocity features are REACHER_V dq (module docstring)


def _reacher_observe(qpos, qvel, mocap_pos):
    """ReacherEasy's s = (shoulder, wrist, their rates, the target's x, y): the target is
    Playground's one mocap body, placed by reset."""
    return jnp.concatenate([qpos, qvel, mocap_pos[0, :2]])


def _reacher_constants(env):
    """The planar arm off Playground's model: link lengths l1, l2 (the hand's and the
    finger's body offsets along their parent's x) and the shoulder's xy; REACHER_V."""
    m = env.mj_model
    links = [m.body_pos[m.body(name).id, 0] for name in ("hand", "finger")]
    return {"links": np.array(links), "base": m.body_pos[m.body("arm").id, :2], "v": REACHER_V}


def reacher_fingertip(c, q):
    """(2,) the fingertip's xy at joint angles q (2,): base + l1 (cos q1, sin q1) + l2
    (cos(q1 + q2), sin(q1 + q2))."""
    l1, l2 = c["links"][0], c["links"][1]
    a, b = q[0], q[0] + q[1]
    return c["base"] + jnp.stack(
        [l1 * jnp.cos(a) + l2 * jnp.cos(b), l1 * jnp.sin(a) + l2 * jnp.sin(b)]
    )


def _reacher_residual(c, s):
    """r = (fingertip - target (2,), dq (2,))."""
    return jnp.concatenate([reacher_fingertip(c, s[:2]) - s[4:6], s[2:4]])


def _reacher_features(c, s):
    """phi = (J(q)^T (target - fingertip) / (l1 + l2)^2 (2,), v dq (2,)), J = d tip / d q (2, 2)
    by forward mode through :func:`reacher_fingertip`."""
    q = s[:2]
    tip, J = reacher_fingertip(c, q), jax.jacfwd(reacher_fingertip, argnums=1)(c, q)
    return jnp.concatenate([J.T @ (s[4:6] - tip) / jnp.sum(c["links"]) ** 2, c["v"] * s[2:4]])


SPECS: dict[str, Spec] = {
    "CartpoleBalance": Spec(
        ("x", "angle", "dx", "dangle"), _qpos_qvel, (1 / 1.8**2, 1 / FALL_ANGLE**2, 1.0, 1.0), 0.0,
        ((-1.0,), (-1.0,), (-1.0,), (-1.0,)), 100,
        "the closed loop's sign over 1 s (envs.gym.pendulum's cart-pole argument)",
        lambda s: jnp.abs(s[1]) > FALL_ANGLE,
    ),
    "PointMass": Spec(
        ("x", "y", "dx", "dy"), _qpos_qvel, (1.0, 1.0, 0.0, 0.0), 0.0,
        ((1.0, 0.0), (0.0, 1.0), (1.0, 0.0), (0.0, 1.0)), 25,
        "each tendon motor pushes its own coordinate forward (coefficient 1, gear +0.1)",
    ),
    "ReacherEasy": Spec(
        ("shoulder", "wrist", "dshoulder", "dwrist", "target_x", "target_y"), _reacher_observe,
        (1.0, 1.0, 0.0, 0.0), 0.0,
        ((1.0, 0.0), (0.0, 1.0), (1.0, 0.0), (0.0, 1.0), (0.0, 0.0), (0.0, 0.0)), 25,
        "each motor (gear +0.05) turns its own joint forward; no control moves the target",
        carry=("mocap_pos",), constants=_reacher_constants, residual=_reacher_residual,
        terms=("tip_x - target_x", "tip_y - target_y", "dshoulder", "dwrist"),
        features=_reacher_features,
    ),
}  # fmt: skip


def add_spec(env_id: str, spec: Spec, *, replace: bool = False) -> None:
    """Make Playground's ``env_id`` learnable as ``task = "playground"`` with ``spec`` (tasks
    built before are rebuilt from it). ValueError if the id has a spec already (unless
    ``replace``) or the spec is malformed."""
    if env_id in SPECS and not replace:
        raise ValueError(f"add_spec: {env_id!r} has a spec; pass replace=True to replace it")
    n, n_r = len(spec.state), len(spec.cost_terms)
    S = np.asarray(spec.S, float)
    if len(spec.Q) != n_r or S.ndim != 2 or S.shape[0] != n:
        raise ValueError(
            f"add_spec: expected Q ({n_r},) for the cost's terms {spec.cost_terms} and S ({n},"
            f" m) for the state {spec.state}, got Q {len(spec.Q)} entries and S {S.shape}"
        )
    if (spec.residual is None) != (not spec.terms):
        raise ValueError("add_spec: expected a residual with its terms' names, or neither")
    SPECS[env_id] = spec
    make_task.cache_clear()  # a task built from the old spec is stale


@dataclasses.dataclass(frozen=True)
class Config:
    """The [env] table of ``task = "playground"``. Empty / 0 / () fields take the id's
    :class:`Spec` or Playground's own value."""

    id: str = "CartpoleBalance"
    """Playground's environment id (one with a :class:`Spec`: CartpoleBalance, PointMass,
    ReacherEasy)."""
    H: int = 0
    """Horizon: control steps per update (0: the spec's; windows never cross an episode)."""
    Q: tuple[float, ...] = ()
    """Diagonal of the surrogate's weights, one per state entry, or per term of the spec's
    residual where it has one (ReacherEasy: tip - target x, y, dshoulder, dwrist; empty: the
    spec's)."""
    R: float | None = None
    """Weight of 1/2 |u|^2 (>= 0; left out: the spec's)."""
    episode_length: int = 0
    """Control steps per episode (0: Playground's, 1000; scores always use Playground's)."""
    noise_std: float = 0.0
    """Standard deviation of the Gaussian noise on each control (ctrl units)."""
    dead_cost: float = 1.0
    """The one-step cost logged for each masked step after a non-finite state."""
    score_episodes: int = 20
    """Episodes per seed in which ``pgsd run`` scores each method's final policy by
    Playground's return (0: no scoring)."""
    score_every: int = 0
    """Learner steps between the points at which ``pgsd run`` also scores the learning curve's
    parameters (a multiple of H; 0: none)."""

    def __post_init__(self):
        load.check_id(self.id, SPECS)
        spec = SPECS[self.id]
        n = len(spec.cost_terms)
        object.__setattr__(self, "H", self.H or spec.H)
        object.__setattr__(self, "Q", tuple(self.Q) or spec.Q)
        object.__setattr__(self, "R", spec.R if self.R is None else self.R)
        check_positive("env.H", self.H, integer=True)
        if isinstance(self.R, bool) or not (isinstance(self.R, int | float) and self.R >= 0):
            raise ValueError(f"env.R: expected a weight >= 0, got {self.R!r}")
        if len(self.Q) != n or not all(q >= 0 for q in self.Q):
            raise ValueError(
                f"env.Q: expected {n} weights >= 0 ({', '.join(spec.cost_terms)}), got {self.Q}"
            )
        for name in ("noise_std", "dead_cost"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"env.{name}: expected >= 0, got {getattr(self, name)}")
        for name in ("episode_length", "score_episodes", "score_every"):
            value = getattr(self, name)
            if isinstance(value, bool) or not (isinstance(value, int) and value >= 0):
                raise ValueError(f"env.{name}: expected an integer >= 0, got {value!r}")
        if self.score_every % self.H:
            raise ValueError(
                f"env.score_every: expected a multiple of env.H = {self.H}, got {self.score_every}"
            )

    @property
    def length(self) -> int:
        """Control steps per learner episode (``episode_length`` or Playground's)."""
        return self.episode_length or load.episode_length(self.id)

    @property
    def eval_steps(self) -> int:
        """Steps of ``pgsd run``'s evaluation pass: one episode."""
        return self.length


class Params(NamedTuple):
    """state0: a Playground State from env.reset (its data the template of every step's);
    constants: the spec's ``constants(env)`` (None without)."""

    state0: object
    constants: object = None


def to_state(params: Params, x, carry: tuple[str, ...] = ()):
    """Playground's State at the physics state x = (qpos, qvel, qacc_warmstart, *carried),
    the carried Data fields named by ``carry``."""
    qpos, qvel, warm, *rest = x
    data = params.state0.data.replace(
        qpos=qpos, qvel=qvel, qacc_warmstart=warm, **dict(zip(carry, rest, strict=True))
    )
    return params.state0.replace(data=data)


def of_state(state, carry: tuple[str, ...] = ()):
    """x = (qpos, qvel, qacc_warmstart, *the Data fields named by carry) of a Playground
    State."""
    return of_data(state.data, carry)


def of_data(d, carry: tuple[str, ...] = ()):
    """x of MJX Data (:func:`of_state`)."""
    return (d.qpos, d.qvel, d.qacc_warmstart, *(getattr(d, name) for name in carry))


def mjx_substeps(model, data, u, n_substeps: int):
    """Playground's physics step: ``n_substeps`` MJX steps at ctrl = u (as
    ``mujoco_playground``'s ``mjx_env.step``), on ``model``."""
    mjx = _mjx.mjx()
    for _ in range(n_substeps):  # unrolled: with the solver off the data's shapes change
        data = mjx.step(model, data.replace(ctrl=u))
    return data


def free_model(model):
    """``model`` with MuJoCo's constraint solver off (``DisableBit.CONSTRAINT``)."""
    mjx = _mjx.mjx()
    flags = model.opt.disableflags | mjx.DisableBit.CONSTRAINT
    return model.replace(opt=model.opt.replace(disableflags=flags))


def solver_safe_step(env, step, carry: tuple[str, ...] = ()):
    """``step(params, x, u) -> x'`` (Playground's) with forward-mode tangents that MJX's
    constraint solver does not spoil: where no constraint acts in the step (MuJoCo's
    ``qfrc_constraint`` is 0), the tangent of the same step with the solver off, which then
    has the same value and the same derivative; elsewhere the solver's own, non-finite entries
    set to 0.

    Why (measured on these models): MJX's Newton solver ends each iteration with a line
    search whose Newton point is ``alpha - deriv_0 / deriv_1``. When no constraint is active
    and the solver starts at (or next to) the unconstrained optimum, the search direction is 0
    or nearly, deriv_1 too, and the update ``qacc + improved * search * alpha`` adds 0 in the
    primal but 0 * inf, or a tiny number times a huge one, in the tangent. From theta = 0 on
    CartpoleBalance, 4 of 8 reset keys met an infinite Jacobian entry within 41 steps, and the
    exact gradient was NaN on most seeds at its first update. ``tests/test_playground.py``
    checks these Jacobians against float64 central differences of MuJoCo C. (Nothing in MJX
    or JAX guards this; written here.)
    """
    model, free = env.mjx_model, free_model(env.mjx_model)
    low, high = ctrl_range(env.mj_model)
    n_sub = env.n_substeps

    def physics(model, params, x, u):
        data = to_state(params, x, carry).data
        d = mjx_substeps(model, data, jnp.clip(u, low, high).astype(data.qpos.dtype), n_sub)
        return of_data(d, carry), d.qfrc_constraint

    safe = jax.custom_jvp(step)

    @safe.defjvp
    def _(primals, tangents):
        y = step(*primals)
        (_, force), (d_full, _) = jax.jvp(functools.partial(physics, model), primals, tangents)
        _, (d_free, _) = jax.jvp(functools.partial(physics, free), primals, tangents)
        acts = jnp.any(force != 0)

        def pick(a, b):
            return jnp.where(acts, jnp.where(jnp.isfinite(a), a, 0), b)

        return y, jax.tree.map(pick, d_full, d_free)

    return safe


@functools.cache
def make_task(env_id: str, length: int, dead_cost: float) -> Task:
    """The Task of Playground's ``env_id`` (module docstring), episodes of ``length`` steps."""
    env, spec = load.load_env(env_id), SPECS[env_id]
    low, high = ctrl_range(env.mj_model)
    n, m, carry = len(spec.state), env.action_size, spec.carry

    def init(params, key):
        return of_state(env.reset(key), carry)

    def playground_step(params, x, u):
        return of_state(env.step(to_state(params, x, carry), jnp.clip(u, low, high)), carry)

    step = solver_safe_step(env, playground_step, carry)

    def observe(params, x, t):
        return spec.observe(x[0], x[1], *x[3:])

    def reference(params, t):
        return jnp.zeros(n, x_dtype(params))

    if spec.features is None:
        k = n

        def features(params, s, t):
            return s
    else:
        c = spec_constants(env_id)
        k = jax.eval_shape(spec.features, c, jax.ShapeDtypeStruct((n,), jnp.float32)).shape[0]

        def features(params, s, t):
            return spec.features(params.constants, s)

    def terminated(params, s):
        bad = ~jnp.all(jnp.isfinite(s))
        return bad if spec.fallen is None else bad | spec.fallen(s)

    task = Task(f"playground_{env_id}", n, m, k, init, step, observe, reference, features)
    return task._replace(episode=Episode(length, terminated, dead_cost))


def x_dtype(params: Params):
    return params.state0.data.qpos.dtype


def spec_constants(env_id: str):
    """The spec's ``constants(env)`` of ``env_id`` as float arrays (None without)."""
    spec = SPECS[env_id]
    if spec.constants is None:
        return None
    f = float_dtype()
    return jax.tree.map(lambda a: jnp.asarray(a, f), spec.constants(load.load_env(env_id)))


@functools.cache
def jitted_reset(env_id: str):
    """``jax.jit(env.reset)`` of Playground's ``env_id``, one per id (compiled once)."""
    return jax.jit(load.load_env(env_id).reset)


def build(cfg: Config) -> Problem:
    """The Problem of ``cfg.id`` (module docstring): theta0 = 0 (no stabilising start)."""
    spec = SPECS[cfg.id]
    f = float_dtype()
    state0 = jax.tree.map(
        lambda a: a.astype(f) if jnp.issubdtype(a.dtype, jnp.floating) else a,
        jitted_reset(cfg.id)(jax.random.PRNGKey(0)),
    )
    task = make_task(cfg.id, cfg.length, float(cfg.dead_cost))
    c = spec_constants(cfg.id)
    cost_params = {"Q": jnp.asarray(cfg.Q, f), "R": jnp.full(task.m, cfg.R, f)}
    if spec.residual is None:
        cost = costs.quadratic()
    else:
        cost, cost_params = costs.quadratic_residual(spec.residual), {**cost_params, "c": c}
    return make_problem(
        task,
        cost,
        H=cfg.H,
        params=Params(state0, c),
        cost_params=cost_params,
        S=np.asarray(spec.S, np.float32),
        noise_std=cfg.noise_std,
        diverge_cost=1e3,
    )

"""REINFORCE (likelihood ratio) for the paper's parameter-noise policy, with and without resets.

The noisy policy is u_t = (theta + eps_t)^T phi(s_t, t), eps_t (k, m) with entries ~ N(0, sigma^2),
independent per step (zero where the mask forces a parameter to zero); for any other policy
u_t = apply(theta + eps_t, phi_t) with eps_t on every leaf of the theta pytree. The score of
eps_t with
respect to theta is eps_t / sigma^2, and eps_t cannot change costs before step t, so with
c_j the one-step cost of step j and G_t = sum_{j >= t} c_j the cost-to-go within the window,

    (1/H) d E[J] / d theta = (1/H) E[ sum_t (eps_t / sigma^2) (G_t - b_t) ]

for any baseline b_t that does not depend on eps_t, ..., eps_{H-1} (Williams 1992; the cost-to-go
form is GPOMDP's). The 1/H puts g on Algorithm 1's scale, so E[g] equals the exact estimator's g
wherever J is quadratic in theta (the tests check this on a linear system).

* ``reinforce`` (with resets): the simulator is reset to the window's start (trace.x0 at step
  trace.t[0]) and K noisy H-step episodes run from there with fresh control noise, vmapped; the
  executed window itself runs the noise-free policy and only it advances time. Baseline: for
  episode e, the mean G_t of the other K - 1 episodes (leave-one-out, so K >= 2).
* ``reinforce_noreset``: the executed window is itself run with the noisy policy (the learner
  draws eps; Trace.eps holds it) and is the only episode. Baseline ("state"):
  b_t = sum_{j >= t} c_state(t_{j+1}, s_t - s*_t), the cost-to-go if the deviation at s_t stayed;
  it depends only on the past, so the estimate stays unbiased. ``baseline="none"`` drops it.

``reinforce(noise="action")`` perturbs the controls instead of the parameters (the usual choice
for a network): u_t = apply(theta, phi_t) + a_t, a_t ~ N(0, sigma^2 I), with score
(d u_t/d theta)^T a_t / sigma^2, summed over the K episodes by one vjp of the policy.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from pgsd_jax._checks import check_positive
from pgsd_jax.core.costs import step_costs
from pgsd_jax.core.rollout import replay, rollout, sample_noise, trace_costs
from pgsd_jax.estimators.base import Estimator
from pgsd_jax.estimators.pgsd import policy_gradient

Array = jax.Array
BASELINES = ("state", "none")
NOISES = ("parameter", "action")


def check_sigma(name: str, sigma) -> float:
    """sigma as a float; ValueError naming ``method.<name>.sigma`` unless it is > 0."""
    check_positive(f"method.{name}.sigma", sigma)
    return float(sigma)


def check_count(name: str, field: str, value, low: int) -> int:
    """value as an int; ValueError naming ``method.<name>.<field>`` unless an integer >= low."""
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise ValueError(f"method.{name}.{field}: expected an integer >= {low}, got {value!r}")
    return value


def cost_to_go(c: Array) -> Array:
    """G_t = sum_{j >= t} c_j along the last axis. c: (..., H) -> (..., H)."""
    return jnp.flip(jnp.cumsum(jnp.flip(c, -1), -1), -1)


def score_gradient(eps, advantage: Array, sigma: float):
    """(1/H) sum_t eps_t (G_t - b_t) / sigma^2, averaged over any leading episode axes.

    eps: (..., H, k, m), or a pytree whose leaves are (..., H, *leaf shape); advantage: (..., H)
    -> (k, m) (theta's structure)."""
    H = advantage.shape[-1]
    episodes = advantage.size // H
    lead = advantage.ndim

    def one(e):
        idx = "kmabcdefgij"[: e.ndim - lead]
        spec = f"...h,...h{idx}->{idx}"  # "...h,...hkm->km" for the linear policy
        return jnp.einsum(spec, advantage, e) / (episodes * H * sigma**2)

    return jax.tree.map(one, eps)


def state_baseline(problem, trace) -> Array:
    """b_t = sum_{j=t}^{H-1} c_state(t_{j+1}, s_t - s*_t): the cost-to-go if the deviation at
    s_t stayed for the rest of the window. Depends on s_t only (not on eps_t). -> (H,)."""
    H = trace.w.shape[0]
    e = trace.s[:-1] - trace.ref[:-1]  # (H, n): deviation at s_t
    at_later_times = jax.vmap(problem.cost.state, (None, 0, None))
    c = jax.vmap(lambda e_t: at_later_times(problem.cost_params, trace.t[1:], e_t))(e)
    # c[t, j] = c_state(t_{j+1}, e_t)
    later = jnp.arange(H)[None, :] >= jnp.arange(H)[:, None]
    return jnp.sum(jnp.where(later, c, 0.0), axis=1)


def reinforce(sigma: float = 0.1, K: int = 10, noise: str = "parameter") -> Estimator:
    """REINFORCE with resets: K noisy episodes from the window's start state per update.

    sigma: noise standard deviation (> 0); K: episodes per update (>= 2, for the leave-one-out
    baseline); noise: 'parameter' (eps on every parameter, the paper's) or 'action' (a_t on
    the controls; see the module docstring). Costs K extra H-step windows per update."""
    sigma = check_sigma("reinforce", sigma)
    K = check_count("reinforce", "K", K, 2)
    if noise not in NOISES:
        raise ValueError(f"method.reinforce.noise: expected one of {NOISES}, got {noise!r}")

    def episodes(problem, theta, trace, key):
        """K episodes from trace.x0: (eps (K, H, k, m), one-step costs (K, H))."""

        def one(k):
            tr, _ = rollout(problem, theta, trace.x0, trace.t[0], trace.u_prev, k, problem.H, sigma)
            return tr.eps, trace_costs(problem, tr)

        return jax.vmap(one)(jax.random.split(key, K))

    def action_episodes(problem, theta, trace, key):
        """K episodes with action noise: (a (K, H, m), phi (K, H, k), one-step costs (K, H))."""
        task, params = problem.task, problem.params

        def one(k):
            w, _ = sample_noise(problem, k, problem.H)
            a = sigma * jax.random.normal(jax.random.split(k)[1], w.shape, w.dtype)
            tr = trace._replace(w=w, eps=jax.tree.map(jnp.zeros_like, trace.eps))
            s, u = replay(problem, theta, tr, a)
            phi = jax.vmap(task.features, (None, 0, 0))(params, s[:-1], trace.t[:-1])
            cp = problem.cost_params
            c = step_costs(problem.cost, cp, s, trace.ref, u, trace.u_prev, trace.t)
            return a, phi, c

        return jax.vmap(one)(jax.random.split(key, K))

    def gradient(problem, theta, trace, key):
        if noise == "action":
            a, phi, c = action_episodes(problem, theta, trace, key)
            G = cost_to_go(c)
            b = (G.sum(0, keepdims=True) - G) / (K - 1)
            v = a * (G - b)[..., None] / sigma**2  # (K, H, m)
            H, m = v.shape[1], v.shape[2]
            # policy_gradient averages over its K H rows: (1/(K H)) sum_{e,t} (du/dtheta)^T v.
            return policy_gradient(
                phi.reshape(K * H, -1), v.reshape(K * H, m), problem.policy, theta
            )
        eps, c = episodes(problem, theta, trace, key)
        G = cost_to_go(c)  # (K, H)
        b = (G.sum(0, keepdims=True) - G) / (K - 1)  # leave-one-out mean
        return score_gradient(eps, G - b, sigma)

    return Estimator("reinforce", gradient, sigma=0.0, replays=float(K))


def reinforce_noreset(sigma: float = 0.1, baseline: str = "state") -> Estimator:
    """REINFORCE from the single executed (noisy) window, no resets.

    sigma: parameter-noise standard deviation of the executed policy (> 0); baseline: 'state'
    (see the module docstring) or 'none'. No extra simulation."""
    sigma = check_sigma("reinforce_noreset", sigma)
    if baseline not in BASELINES:
        raise ValueError(
            f"method.reinforce_noreset.baseline: expected one of {BASELINES}, got {baseline!r}"
        )

    def gradient(problem, theta, trace, key):
        G = cost_to_go(trace_costs(problem, trace))
        b = state_baseline(problem, trace) if baseline == "state" else 0.0
        return score_gradient(trace.eps, G - b, sigma)

    return Estimator("reinforce_noreset", gradient, sigma=sigma, replays=0.0)

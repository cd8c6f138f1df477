"""Quick probe: PGSD on an MJCF task at a few step sizes (mean cost of the last pass over the
PD start's, diverged seeds). python scripts/mjcf_probe.py XML [alphas] [--set k=v ...]"""

import sys
import time

import jax
import numpy as np
import optax

import pgsd_jax.envs.mjcf as mj
from pgsd_jax import estimators, make_learner

xml = sys.argv[1]
alphas = [float(a) for a in sys.argv[2].split(",")] if len(sys.argv) > 2 else [0.1]
extra = dict(a.split("=", 1) for a in sys.argv[3:])


def _value(text: str):
    if text in ("true", "false"):
        return text == "true"
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text  # e.g. backend=native


kw = {k: _value(v) for k, v in extra.items() if k not in ("steps", "seeds")}
steps, seeds = int(extra.get("steps", 2000)), int(extra.get("seeds", 5))
problem = mj.build(mj.Config(xml=xml, **kw))
keys = jax.random.split(jax.random.PRNGKey(0), seeds)
for alpha in [0.0] + alphas:
    learner = make_learner(estimators.make("pgsd"), optax.sgd(alpha), n_updates=steps // problem.H)
    t = time.time()
    r = jax.jit(jax.vmap(learner.run, in_axes=(0, None)))(keys, problem)
    c = np.asarray(r.cost)
    P = problem.params.ref_q.shape[0]
    print(
        f"alpha {alpha:g}: first pass {np.nanmean(c[:, :P]):.3g} last pass "
        f"{np.nanmean(c[:, -P:]):.3g} per seed {np.round(np.nanmean(c[:, -P:], 1), 3)} "
        f"diverged {int(np.asarray(r.diverged).sum())} ({time.time() - t:.1f}s)",
        flush=True,
    )

"""The linear feature policy of the paper: u = theta^T phi(s, t).

theta has shape (k, m): k features, m controls. A mask (k, m) of zeros and ones marks parameters
forced to zero (the car's throttle does not look at the lateral deviation, for instance); the
learner multiplies every gradient by it, so a masked entry that starts at zero stays exactly zero.
"""

from __future__ import annotations

import jax
import numpy as np

Array = jax.Array


def linear_policy(theta: Array, phi: Array) -> Array:
    """u = theta^T phi. theta: (k, m), phi: (k,) -> u: (m,)."""
    return phi @ theta


def pd_theta(rows_p, rows_d, gains_p, gains_d, k: int, m: int) -> np.ndarray:
    """theta (k, m) of a decoupled PD controller u_j = -Kp_j e_j - Kd_j de_j.

    rows_p[j] / rows_d[j]: the feature rows holding control j's position / velocity deviation;
    gains_p[j] / gains_d[j]: the gains in units of those features. Every other entry is zero.
    """
    theta = np.zeros((k, m), np.float32)
    for j in range(m):
        theta[rows_p[j], j] = -gains_p[j]
        theta[rows_d[j], j] = -gains_d[j]
    return theta

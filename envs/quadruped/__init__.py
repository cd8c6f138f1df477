"""A LittleDog-like quadruped jumping its front legs onto a step (the paper's Section IV-C), in MJX.

The model (``quadruped.xml``) is sagittal: a 30 cm, 2.6 kg torso on planar root joints (x, z,
pitch) with one front and one hind two-link leg, each standing for a left-right pair moving
together. The jump is symmetric left-right, so the plane keeps its physics (the tipping about
the hind feet, the push, the landing on the tread) at 7 degrees of freedom instead of 18.
Position servos with torque limits drive the legs; they cannot throw the body off the ground.

One learning step is one trial (H = 1): ``step`` simulates a whole jump, open loop
(:mod:`envs.quadruped.jump`), from the trial's start stance with the control

    u = how far back (m) to shift the torso before the jump,  u = theta^T phi(s),
    phi = ((COM shift - c_1) / a_1, (forward velocity - c_2) / a_2, 1)          k = 3,

then draws the next trial's start (torso centre b0 ahead of the hind feet, forward velocity v0,
uniform in their ranges) from the PRNG key the state carries, so every trial starts afresh,
differently per trial and per seed, and identically for every method (common random numbers).

The learner's state s = (e, COM shift, forward velocity) (n = 3), where e is the signed pitch
error of the last jump, taken from its outcome:

    e = 0 on success,  -|p - p*| when it did not clear,  +|p - p*| when it flipped,

with p the peak pitch of the jump and p* = ``pitch_target``. The cost is the paper's l1 pitch
error W |e| with W = (1, 0, 0), and S = (1, 0, 0)^T: more shift, more pitch. With H = 1, PGSD's
step is then theta <- theta - alpha S^T sign(e) phi = theta + alpha phi when the robot did not
clear, theta - alpha phi when it flipped and theta on success: the paper's rule, with the sign
flipped because our u counts the shift backward. The exact gradient of the same cost is
sign(e) dp/du phi (the l1 error of the failed jumps, through the contact simulation).
"""

from pathlib import Path

from pgsd_jax import files
from pgsd_jax.envs.quadruped import report, survey
from pgsd_jax.envs.quadruped.config import BACKENDS, Config
from pgsd_jax.envs.quadruped.task import (
    TASK,
    TREAD,
    XML,
    Jump,
    Params,
    Trial,
    build,
    load_native,
    make_params,
    make_task,
    native_readout,
    native_task,
    sample_start,
    signed_error,
    simulate,
    simulate_native,
    start_features,
    start_features_native,
)

__all__ = [
    "BACKENDS",
    "TASK",
    "TREAD",
    "XML",
    "Config",
    "Jump",
    "Params",
    "Trial",
    "build",
    "figures",
    "load_native",
    "make_params",
    "make_task",
    "native_readout",
    "native_task",
    "sample_start",
    "signed_error",
    "simulate",
    "simulate_native",
    "start_features",
    "start_features_native",
]


def figures(out_dir, cfg) -> None:
    """Success rate vs trial, histogram of failures before the first climb, summary.md and an
    image strip of a successful and a failed jump, from ``out_dir``/results.npz."""
    out_dir = Path(out_dir)
    results = files.load_npz(out_dir / "results.npz")
    if cfg.env.survey_trials and "pgsd_start" in results:
        survey.run(out_dir, build(cfg.env), results, "pgsd", cfg.env.survey_trials)
    report.write_all(out_dir, cfg)

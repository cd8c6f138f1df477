"""Choosing the car's solver iterations: drive car.xml open loop in native MuJoCo with each
setting and compare positions against a converged solve (200 iterations, tolerance 1e-12).

    python scripts/car_solver_check.py [--seconds 6] [--cone pyramidal|elliptic]

Prints, per (substeps, iterations), the largest position and velocity error over the drive,
with the warm start kept between physics steps (as native MuJoCo does) and with a cold start
at every control step (as the MJX car does: its state x = (qpos, qvel) carries no warm start).
The controls: throttle 0.6, steering 0.3 sin(1.5 t), which turns both ways at 1.5-2 m/s.
"""

from __future__ import annotations

import argparse
import dataclasses

import mujoco
import numpy as np

import pgsd_jax.envs.car as car


def drive(cfg: car.Config, iterations: int, ls_iterations: int, tolerance: float,
          cold: bool, seconds: float) -> np.ndarray:  # fmt: skip
    """(control steps, 4): x, y, vx, vy after each control step."""
    model = car.native_model(cfg)
    model.opt.iterations, model.opt.ls_iterations = iterations, ls_iterations
    model.opt.tolerance = tolerance
    data = mujoco.MjData(model)
    data.qpos[:], data.qvel[:] = car.start_state(model, car.make_track(cfg))
    out = []
    for k in range(int(round(seconds / cfg.control_dt))):
        steer = 0.3 * np.sin(1.5 * k * cfg.control_dt)
        data.ctrl[:] = [0.6, steer, steer]
        if cold:
            data.qacc_warmstart[:] = 0.0
        for _ in range(cfg.substeps):
            mujoco.mj_step(model, data)
        out.append(np.r_[data.qpos[:2], data.qvel[:2]])
    return np.array(out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=6.0)
    parser.add_argument("--cone", default=car.Config.cone, choices=sorted(car.CONES))
    args = parser.parse_args()
    print(f"{args.cone} friction cone")
    for substeps in (2, 4):
        cfg = dataclasses.replace(car.Config(), substeps=substeps, cone=args.cone)
        ref = drive(cfg, 200, 100, 1e-12, False, args.seconds)
        print(f"substeps {substeps} (physics step {1000 * cfg.control_dt / substeps:g} ms)")
        for iterations, ls in ((3, 6), (4, 8), (6, 10), (10, 20)):
            for cold in (False, True):
                err = np.abs(drive(cfg, iterations, ls, 1e-8, cold, args.seconds) - ref)
                print(
                    f"  iterations {iterations:2d} ls {ls:2d} {'cold' if cold else 'warm'}: "
                    f"max position error {err[:, :2].max():.1e} m, velocity {err[:, 2:].max():.1e}"
                    " m/s"
                )


if __name__ == "__main__":
    main()

"""XLA CPU's fusion emitters against the older ones, per paper task, in fresh processes."""

from __future__ import annotations

from pgsd_jax.cli.bench import common
from pgsd_jax.envs import _mjx
from pgsd_jax.experiments import bench, config, experiment

EMITTER_RUNS = {  # task: (config, ((seeds, steps), ...)); the learners are the config's methods
    "arm": ("arm.toml", ((20, 2000), (1000, 500))),
    "car": ("car.toml", ((10, 500),)),
    "quadruped": ("quadruped.toml", ((20, 10),)),
}


def section_emitters(args) -> None:
    """Each task's learners with and without NO_FUSION_EMITTERS, each run in a fresh process
    (an XLA flag precedes jax's start), alternated so that the machine's drift falls on both."""
    flag = (_mjx.NO_FUSION_EMITTERS,)
    print(f"== emitters (one process per run; learners sharded as under `pgsd run`; {flag[0]}) ==")
    for task in args.emitters.split(","):
        if task not in EMITTER_RUNS:
            raise ValueError(
                f"--emitters: unknown task {task!r}; expected some of {sorted(EMITTER_RUNS)}"
            )
        runs = {(): [], flag: []}
        for r in range(args.rounds):
            for flags in ((), flag) if r % 2 == 0 else (flag, ()):
                out = common.child(["--only", "emitters_task", "--model", task], flags)
                runs[flags].append([line.split() for line in out.splitlines()])
        print(f"-- {task} (rounds: {args.rounds}; default -> flag, means over rounds)")
        for i, row in enumerate(runs[()][0]):
            (r0, c0), (r1, c1) = (_mean_row(runs[f], i) for f in ((), flag))
            print(
                f"{' '.join(row[:2]):>20}: {r0:12,.1f} -> {r1:12,.1f} env-steps/s "
                f"({r1 / r0:.2f}x), compile {c0:5.1f} -> {c1:5.1f} s ({c1 / c0:.2f}x)"
            )


def _mean_row(runs, i: int) -> tuple[float, float]:
    """(rate, compile s) of line ``i`` averaged over ``runs`` (each a list of split lines)."""
    return tuple(sum(float(run[i][col]) for run in runs) / len(runs) for col in (2, 3))


def section_emitters_task(args) -> None:
    """One EMITTER_RUNS task (``--model``), in a process section_emitters starts: a line
    ``method seeds=N rate compile_s`` per learner and size."""
    path, sizes = EMITTER_RUNS[args.model]
    cfg = config.load(config.repo_root() / "configs" / path)
    problem, mesh = experiment.build_problem(cfg), common.mesh()
    for seeds, steps in sizes:
        for name in cfg.methods:
            r = bench.learner_rate(problem, cfg.method[name], seeds, steps, 2, mesh=mesh)
            print(f"{name} seeds={seeds} {r.steps_per_s:.3f} {r.compile_s:.3f}", flush=True)

"""Experiment configs: frozen dataclasses, loaded from TOML, validated once outside jit.

A config file (see ``configs/arm.toml``)::

    task = "arm"                  # a name from envs.TASKS
    seeds = 20                    # independent runs, vmapped
    steps = 2000                  # simulator steps per run (a multiple of H)
    methods = ["pgsd", "exact"]   # estimators to run, in order

    [env]                         # the task's own Config (envs.<task>.Config); defaults if absent
    [problem]                     # overrides of the task's defaults: H, S, Q, R, theta0, mask, ...
    [method.pgsd]                 # per method: alpha (step size), optimizer, estimator options
    alpha = 0.1
    [method.lqr]                  # a controller (pgsd_jax.controllers): options only, no alpha

Every error names the offending field, what was expected and what was given.
"""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

OPTIMIZERS = ("sgd", "adam")


def check_positive(name: str, value, *, integer: bool = False) -> None:
    """ValueError unless value is a finite number > 0 (an integer if ``integer``)."""
    ok_type = isinstance(value, int) if integer else isinstance(value, int | float)
    if isinstance(value, bool) or not ok_type or not np.isfinite(value) or value <= 0:
        kind = "a positive integer" if integer else "a positive number"
        raise ValueError(f"{name}: expected {kind}, got {value!r}")


def float_dtype():
    """float32, or float64 inside ``jax.enable_x64(True)`` (for gradient checks)."""
    import jax
    import numpy

    return jax.dtypes.canonicalize_dtype(numpy.float64)


def check_array(name: str, value, shape: tuple[int, ...], what: str = ""):
    """``value`` as a float jax array of exactly ``shape``; ValueError naming the field."""
    import jax.numpy as jnp

    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name}: expected a numeric array of shape {shape}: {err}") from None
    if arr.shape != tuple(shape):
        raise ValueError(f"{name}: expected shape {tuple(shape)} {what}, got {arr.shape}".strip())
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: expected finite entries, got {arr.tolist()}")
    return jnp.asarray(arr, float_dtype())


def is_controller(name: str) -> bool:
    """True for a non-learning controller (``pgsd_jax.controllers``), False for an estimator."""
    from pgsd_jax import controllers

    return name in controllers.names()


def check_method_name(name: str) -> None:
    """ValueError unless ``name`` is a registered estimator or controller."""
    from pgsd_jax import controllers, estimators

    if name not in estimators.names() and name not in controllers.names():
        raise ValueError(
            f"method: unknown estimator {name!r}; expected one of {estimators.names()} "
            f"(or a controller of {controllers.names()})"
        )


@dataclass(frozen=True)
class MethodConfig:
    """One estimator and the optimiser that applies its gradient, or a non-learning controller."""

    name: str
    """Estimator or controller name (``pgsd_jax.estimators.names()``, ``controllers.names()``)."""
    alpha: float | None = None
    """Step size: SGD does theta <- theta - alpha * g, with g already averaged over H. Required
    for estimators; controllers take none."""
    optimizer: str = "sgd"
    """'sgd' (the paper's update) or 'adam' (optax)."""
    options: dict[str, Any] = field(default_factory=dict)
    """Estimator options (e.g. sigma, K for REINFORCE) or controller options; checked by the
    factory."""
    seed_batch: int | None = None
    """Seeds vmapped together. None: all seeds in one vmap (fastest for smooth models). A number
    b: ``jax.lax.map`` over the seeds in vmapped batches of b, one batch after another. A
    performance setting only (the same results to float rounding): forward-mode Jacobians
    through MJX's contact solver are far slower batched over seeds than seed by seed (see
    README, the RC car).
    """

    def __post_init__(self):
        if self.seed_batch is not None:
            check_positive(f"method.{self.name}.seed_batch", self.seed_batch, integer=True)
        if is_controller(self.name):
            if self.alpha is not None:
                raise ValueError(
                    f"method.{self.name}.alpha: {self.name} is a controller and takes no step "
                    f"size, got {self.alpha!r}"
                )
            return
        if self.alpha is None:
            raise ValueError(f"method.{self.name}.alpha: missing; expected a positive step size")
        check_positive(f"method.{self.name}.alpha", self.alpha)
        if self.optimizer not in OPTIMIZERS:
            raise ValueError(
                f"method.{self.name}.optimizer: expected one of {OPTIMIZERS}, "
                f"got {self.optimizer!r}"
            )

    def make(self):
        """(Estimator, optax optimiser)."""
        import optax

        from pgsd_jax import estimators

        opt = optax.sgd(self.alpha) if self.optimizer == "sgd" else optax.adam(self.alpha)
        return estimators.make(self.name, **self.options), opt

    def make_controller(self):
        """The :class:`~pgsd_jax.controllers.Controller` of a controller method."""
        from pgsd_jax import controllers

        return controllers.make(self.name, **self.options)


@dataclass(frozen=True)
class ProblemConfig:
    """Overrides of the task's defaults; None keeps the task's value. Shapes: n states,
    m controls, k features."""

    H: int | None = None
    """Horizon: steps per update."""
    S: tuple | None = None
    """Signed derivative, (n, m)."""
    Q: tuple | None = None
    """Diagonal state weights, (n,) or a time-varying table (P, n)."""
    R: tuple | None = None
    """Diagonal control weights, (m,) or (P, m)."""
    theta0: tuple | None = None
    """Initial parameters, (k, m)."""
    mask: tuple | None = None
    """1 = free, 0 = forced to zero, (k, m)."""
    noise_std: float | tuple | None = None
    """Standard deviation of the Gaussian noise on each control, () or (m,)."""
    diverge_cost: float | None = None
    """A one-step cost above this marks a seed diverged."""


MODEL_BASED = ("exact", "lqr")  # methods that need the simulator's Jacobians


@dataclass(frozen=True)
class ExperimentConfig:
    """A full experiment: a task, a problem, the methods to compare, seeds and length."""

    task: str = "arm"
    """Task name (see ``envs.names()``)."""
    seeds: int = 20
    """Independent runs per method (vmapped)."""
    steps: int = 2000
    """Simulator steps per run; a multiple of H."""
    seed: int = 0
    """Root PRNG seed; seed i of every method uses the same key (common random numbers)."""
    methods: tuple[str, ...] = ("pgsd", "exact")
    """Methods to run, in order; each estimator needs a [method.NAME] section (controllers such
    as lqr may omit theirs)."""
    env: Any = None
    """The task's own Config (a frozen dataclass of envs.<task>)."""
    problem: ProblemConfig = ProblemConfig()
    """Overrides of the task's problem defaults."""
    method: dict[str, MethodConfig] = field(default_factory=dict)
    """Per-method settings, by name."""

    def __post_init__(self):
        import envs

        envs.load(self.task)  # unknown task -> ValueError
        check_positive("seeds", self.seeds, integer=True)
        check_positive("steps", self.steps, integer=True)
        if not isinstance(self.seed, int) or isinstance(self.seed, bool) or self.seed < 0:
            raise ValueError(f"seed: expected an integer >= 0, got {self.seed!r}")
        if not self.methods:
            raise ValueError("methods: expected at least one method name, got []")
        from pgsd_jax import estimators

        if self.native:
            model_based = [name for name in self.methods if name in MODEL_BASED]
            if model_based:
                raise ValueError(
                    f"methods: {model_based} differentiate the simulator, and env.backend = "
                    "'native' (MuJoCo C) gives no derivatives; run them with env.backend = 'mjx'"
                )
        for name in self.methods:
            check_method_name(name)
            options = self.method[name].options if name in self.method else {}
            if is_controller(name):
                MethodConfig(name, options=options).make_controller()
                continue
            estimators.make(name, **options)
            if name not in self.method:
                raise ValueError(
                    f"method.{name}: no settings for method {name!r}; add a [method.{name}] "
                    "section with at least alpha = <step size>"
                )

    @property
    def native(self) -> bool:
        """Whether the task's physics is native MuJoCo C (``env.backend = "native"``)."""
        return getattr(self.env, "backend", None) == "native"

    def to_dict(self) -> dict:
        """Plain data (for meta.json and hashing)."""
        out = dataclasses.asdict(self)
        out["methods"] = list(self.methods)
        return out


def freeze(value):
    """TOML lists as (nested) tuples, so configs compare equal and hash."""
    if isinstance(value, list | tuple):
        return tuple(freeze(v) for v in value)
    return value


def _from_fields(cls, data: dict, where: str, **extra):
    """cls(**data) after checking every key is a field of cls."""
    names = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(data) - set(names))
    if unknown:
        raise ValueError(f"config: unknown key(s) {unknown} in {where}; expected some of {names}")
    return cls(**{k: freeze(v) for k, v in data.items()}, **extra)


def from_dict(raw: dict) -> ExperimentConfig:
    """An :class:`ExperimentConfig` from the parsed TOML dict."""
    import envs

    raw = dict(raw)
    top = {f.name for f in dataclasses.fields(ExperimentConfig)}
    unknown = sorted(set(raw) - top)
    if unknown:
        raise ValueError(
            f"config: unknown top-level key(s) {unknown}; expected some of {sorted(top)}"
        )
    task = raw.get("task", ExperimentConfig.task)
    module = envs.load(task)
    raw["env"] = _from_fields(module.Config, raw.get("env", {}), f"[env] (task {task!r})")
    raw["problem"] = _from_fields(ProblemConfig, raw.get("problem", {}), "[problem]")
    methods = {}
    for name, section in raw.get("method", {}).items():
        if not isinstance(section, dict):
            raise ValueError(
                f"method.{name}: expected a table like [method.{name}], got {section!r}"
            )
        section = dict(section)
        if "alpha" not in section and not is_controller(name):
            raise ValueError(f"method.{name}.alpha: missing; expected a positive step size")
        known = {f.name for f in dataclasses.fields(MethodConfig)} - {"name", "options"}
        options = {k: v for k, v in section.items() if k not in known}
        base = {k: v for k, v in section.items() if k in known}
        options = {k: freeze(v) for k, v in options.items()}
        methods[name] = MethodConfig(name=name, options=options, **base)
    raw["method"] = methods
    if "methods" in raw:
        raw["methods"] = tuple(raw["methods"])
    return ExperimentConfig(**raw)


def set_override(raw: dict, assignment: str) -> None:
    """Apply ``a.b.c=VALUE`` (VALUE in TOML syntax, bare words as strings) to a raw config dict."""
    if "=" not in assignment:
        raise ValueError(
            f"--set: expected KEY=VALUE (e.g. method.pgsd.alpha=0.1), got {assignment!r}"
        )
    key, text = assignment.split("=", 1)
    try:
        value = tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        value = text
    *path, last = key.strip().split(".")
    node = raw
    for part in path:
        node = node.setdefault(part, {})
        if not isinstance(node, dict):
            raise ValueError(f"--set {key}: {part!r} is not a table")
    node[last] = value


def load_raw(path: str | Path) -> dict:
    """The parsed TOML of a config file."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"config: no such file {str(path)!r}")
    with path.open("rb") as f:
        return tomllib.load(f)


def load(path: str | Path, overrides: tuple[str, ...] = ()) -> ExperimentConfig:
    """Load and validate a TOML experiment config, applying ``--set`` style overrides."""
    raw = load_raw(path)
    for item in overrides:
        set_override(raw, item)
    return from_dict(raw)


def repo_root() -> Path:
    """The checkout that holds configs/ (an editable install)."""
    return Path(__file__).resolve().parent.parent


def default_config_path() -> Path:
    """The built-in default experiment: configs/arm.toml."""
    return repo_root() / "configs" / "arm.toml"

"""Bad input is rejected before anything compiles, with the field, the expectation and the value."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest

from pgsd_jax import cli, config, experiment

ROOT = Path(__file__).resolve().parent.parent


def raw_arm(**changes):
    raw = config.load_raw(ROOT / "configs" / "arm.toml")
    for key, value in changes.items():
        config.set_override(raw, f"{key}={value}")
    return raw


def build(raw):
    return experiment.build_problem(config.from_dict(raw))


def test_the_default_config_is_the_arm_file_and_equals_the_built_in_defaults():
    cfg = config.load(config.default_config_path())
    assert cfg.task == "arm" and cfg.seeds == 20 and cfg.steps == 2000
    assert cfg.methods == ("pgsd", "exact")
    import envs.arm as arm

    # Every [env] value written in the file is the dataclass default (no drift between them).
    assert cfg.env == arm.Config()


@pytest.mark.parametrize(
    "changes, pattern",
    [
        ({"problem.S": "[[1, 0], [0, 1]]"}, r"S: expected shape \(4, 2\).*got \(2, 2\)"),
        ({"problem.theta0": "[[0, 0]]"}, r"theta0: expected shape \(7, 2\).*got \(1, 2\)"),
        ({"problem.mask": "[[1, 0, 1]]"}, r"mask: expected shape \(7, 2\).*got \(1, 3\)"),
        ({"problem.Q": "[1, 1, 0]"}, r"Q: expected the diagonal as shape \(4,\).*got shape \(3,\)"),
        ({"problem.R": "[1, 1, 1]"}, r"R: expected the diagonal as shape \(2,\)"),
        ({"problem.Q": "[1, -1, 0, 0]"}, r"Q: expected finite entries >= 0"),
        ({"problem.R": "[0, -0.5]"}, r"R: expected finite entries >= 0"),
        ({"problem.H": "0"}, r"H: expected a positive integer, got 0"),
        ({"problem.H": "-5"}, r"H: expected a positive integer, got -5"),
        ({"problem.H": "7"}, r"steps: expected a multiple of H = 7"),
        ({"problem.mask": "[[2, 1]] * 7".replace(" * 7", "")}, r"mask: expected shape"),
    ],
)
def test_bad_problem_fields_name_the_field_and_the_expected_shape(changes, pattern):
    with pytest.raises(ValueError, match=pattern):
        build(raw_arm(**changes))


@pytest.mark.parametrize(
    "changes, pattern",
    [
        (
            {"method.pgsd.alpha": "-0.1"},
            r"method\.pgsd\.alpha: expected a positive number, got -0\.1",
        ),
        ({"method.pgsd.alpha": "0"}, r"method\.pgsd\.alpha: expected a positive number, got 0"),
        ({"method.pgsd.optimizer": '"lbfgs"'}, r"method\.pgsd\.optimizer: expected one of"),
        (
            {"method.pgsd.seed_batch": "0"},
            r"method\.pgsd\.seed_batch: expected a positive integer, got 0",
        ),
        ({"method.pgsd.sigma": "0.1"}, r"method\.pgsd: unknown option\(s\) \['sigma'\]"),
        ({"methods": '["pgsd", "magic"]'}, r"method: unknown estimator 'magic'; expected one of"),
        ({"task": '"submarine"'}, r"task: unknown task 'submarine'; expected one of"),
        ({"problem.gamma": "0.9"}, r"unknown key\(s\) \['gamma'\] in \[problem\]"),
        ({"env.mass": "2.0"}, r"unknown key\(s\) \['mass'\] in \[env\]"),
        ({"sedes": "3"}, r"unknown top-level key\(s\) \['sedes'\]"),
        ({"seeds": "0"}, r"seeds: expected a positive integer, got 0"),
        ({"steps": "-10"}, r"steps: expected a positive integer, got -10"),
        ({"env.noise_std": "-1.0"}, r"env\.noise_std: expected >= 0"),
        ({"env.radii": "[0.9, 0.9]"}, r"leaves the arm's reach"),
    ],
)
def test_bad_config_values_are_rejected_with_the_field_named(changes, pattern):
    with pytest.raises(ValueError, match=pattern):
        build(raw_arm(**changes))


def test_a_method_without_settings_is_an_error():
    raw = raw_arm()
    del raw["method"]["exact"]
    with pytest.raises(ValueError, match=r"method\.exact: no settings.*alpha"):
        config.from_dict(raw)


def test_overrides_parse_toml_values_and_reach_the_config():
    cfg = config.from_dict(raw_arm(**{"method.pgsd.alpha": "2.5", "problem.H": "10", "seeds": "3"}))
    assert cfg.method["pgsd"].alpha == 2.5 and cfg.problem.H == 10 and cfg.seeds == 3
    assert dataclasses.asdict(cfg.env) == dataclasses.asdict(
        config.load(config.default_config_path()).env
    )


def test_cli_reports_bad_input_as_an_error_with_exit_status_2(capsys, tmp_path):
    code = cli.main(["run", "--methods", "pgsd,nope", "--out", str(tmp_path)])
    assert code == 2
    err = capsys.readouterr().err
    assert re.search(r"pgsd: error: method: unknown estimator 'nope'", err)
    assert cli.main(["run", str(tmp_path / "missing.toml")]) == 2
    assert "no such file" in capsys.readouterr().err
    assert cli.main(["run", "--set", "problem.S=[[1,1]]", "--out", str(tmp_path)]) == 2
    assert "S: expected shape (4, 2)" in capsys.readouterr().err
    assert not (tmp_path / "results.npz").exists()


def test_check_array_rejects_ragged_and_non_finite_values():
    with pytest.raises(ValueError, match="S: expected a numeric array"):
        config.check_array("S", [[1, 0], [1]], (2, 2))
    with pytest.raises(ValueError, match="S: expected finite entries"):
        config.check_array("S", [[1, np.nan], [0, 1]], (2, 2))

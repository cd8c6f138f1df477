"""A tuned model-error sweep on the linear system, read back as cost against model error."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pgsd_jax.experiments import experiment
from pgsd_jax.experiments.sweeps import run as sweeps_run
from pgsd_jax.experiments.sweeps import spec, table, versus
from pgsd_jax.experiments.sweeps.store import Store

RAW = {
    "base": {
        "task": "linear",
        "seeds": 3,
        "steps": 60,
        "methods": ["pgsd"],
        "method": {"pgsd": {"alpha": 0.05}, "model": {"alpha": 0.05}},
    },
    "sweep": {"tune": True, "tune_seeds": 2, "evaluate": False},
    "grid": [
        {"method": ["pgsd"]},
        {"method": ["model"], "method.model.scale": [{"B": 0.5}, {"B": 2.0}]},
    ],
}


def test_crossings_interpolate_in_log_x():
    # d = y - ref: +1, -1, +1 -> crossings halfway in log x: sqrt(0.5) and sqrt(2)
    got = versus.crossings([0.5, 1.0, 2.0], [3.0, 1.0, 3.0], 2.0)
    np.testing.assert_allclose(got, [np.sqrt(0.5), np.sqrt(2.0)], rtol=1e-12)
    # a quarter of the way: d = 3 then -1 -> t = 3/4 of the log interval
    np.testing.assert_allclose(versus.crossings([1.0, 16.0], [5.0, 1.0], 2.0), [16**0.75])
    assert versus.crossings([1.0, 2.0], [3.0, np.nan], 2.0) == []
    assert versus.crossings([1.0, 2.0], [1.0, 1.5], 2.0) == []


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    root = tmp_path_factory.mktemp("model_error")
    sw = spec.from_dict(RAW)
    summary = sweeps_run.run_sweep(sw, root)
    assert summary.failed == [] and summary.finished == 3
    return root, sw


@pytest.mark.slow
def test_tuned_cells_run_with_the_chosen_step_and_record_it(store):
    root, sw = store
    st = Store(root)
    for cell in sw.cells:
        arrays, meta = st.load(cell.hash)
        tuned = meta["tune"]
        method = cell.method
        assert tuned["alpha0"] == 0.05
        assert meta["config"]["method"][method]["alpha"] == 0.05  # the cell as hashed
        (entry,) = [e for e in table.entries(root) if e.hash == cell.hash]
        assert entry.keys["alpha"] == tuned["alpha"]  # tables and plots show the tuned step
        assert tuned["cost"]["seeds"] == 2 and tuned["cost"]["cells"] >= 7
        # validated on 20 fresh seeds: the last step size tried there is the choice, stable
        assert tuned["validation"][-1][0] == tuned["alpha"] and tuned["validation"][-1][1] == 0
        # the stored run is the learner at the tuned step size (a direct run, same seeds)
        chosen = dataclasses.replace(cell.config.method[method], alpha=tuned["alpha"])
        cfg = dataclasses.replace(cell.config, method={method: chosen})
        res, _ = experiment.learn(
            experiment.build_problem(cfg), chosen, experiment.seed_keys(cfg), cfg.steps
        )
        np.testing.assert_allclose(res.cost, arrays[f"{method}_cost"], rtol=1e-6)
    # a second run finds every cell done (the tune setting is part of the identity)
    assert sweeps_run.run_sweep(sw, root).skipped == 3


@pytest.mark.slow  # its store is a tuned sweep: learning curves, 7 s of the fast subset
def test_versus_lines_references_and_text(store, tmp_path):
    root, _ = store
    path, data = versus.figure(root, "scale.B", tmp_path / "v.png")
    assert path.is_file()
    assert list(data["lines"]) == ["model"]
    assert [x for x, _ in data["lines"]["model"]] == [0.5, 2.0]
    assert len(data["references"]) == 1
    rows = {r["hash"]: r for r in table.table_rows(root)}
    (ref,) = data["references"].values()
    assert ref["final"] == rows[ref["hash"]]["final"]
    (c,) = data["comparisons"]
    finals = [row["final"] for _, row in data["lines"]["model"]]
    lower = [x for x, f in zip([0.5, 2.0], finals, strict=True) if f > ref["final"]]
    assert c["reference_lower"] == lower
    text = versus.text(data)
    assert "scale.B=0.5" in text and "model vs" in text
    with pytest.raises(ValueError, match="--x scale.C: no finished cell"):
        versus.versus(root, "scale.C")
    with pytest.raises(ValueError, match="--reference"):
        versus.versus(root, "scale.B", reference=["method=exact"])

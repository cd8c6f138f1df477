"""Every number a page states comes from a record its paragraph reads (DESIGN convention 13),
or is listed as a paper number, constant or config value in docs/results/constants.json.

A page is split into paragraphs (blank-line separated, fenced code blocks taken out first). A
paragraph *reads* the records its mkdocs-macros name: ``rec.NAME``, ``command("NAME")``,
``provenance("NAME")``, ``table("NAME")``, ``ranking("NAME")``, ``ran.NAME`` (the config it
ran with), and a variable the page set with ``{% set v = rec.NAME ... %}``. Its prose and
tables are scanned with inline code, HTML comments, links' targets and the macro expressions
themselves taken out. Every remaining number with a decimal point, an exponent or a percent
sign, and every integer of two or more digits, must equal a number of a record that paragraph
reads (or of the constants file) at the precision it is printed with (``21.6`` is backed by
21.63; ``336`` by 335.7; ``75.9%`` by 0.759; ``1.5k`` by 1,512). So a number typed by hand fails
even where some other record happens to hold it, and a measured number beside a macro must come
from the record that macro reads. Single digits are structure (``H = 5``, ``Fig. 4``) and are
not checked.
"""

from __future__ import annotations

import importlib.util
import inspect
import json
import math
import re
import sys
import types
from pathlib import Path

import numpy as np
import pytest

from pgsd_jax.experiments import provenance, records

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "docs" / "results"
PAGES = [REPO / "README.md", *sorted((REPO / "docs").rglob("*.md"))]
CITED = ("constants", "published_returns")  # listed by hand with their sources, not measured

_STRIP = [
    re.compile(r"^(\s*)(`{3,}|~{3,}).*?^\1\2\s*$", re.S | re.M),  # fenced code blocks
    re.compile(r"<!--.*?-->", re.S),  # HTML comments (doctest directives)
    re.compile(r"\{\{.*?\}\}|\{%.*?%\}", re.S),  # macros: they read records
    re.compile(r"`(?:[^`\n]|\n(?![ \t]*\n))*`"),  # inline code (may wrap a line): commands, keys
    re.compile(r"\]\([^)]*\)"),  # link and image targets
    re.compile(r"https?://\S+"),
    re.compile(r"\b\d{4}-\d{2}-\d{2}\b"),  # dates
]
NUMBER = re.compile(
    r"(?<![\w.\-])(?<!\d,)(\d{1,3}(?:,\d{3})+|\d+(?:\.\d+)?(?:e[-+]?\d+)?)"
    r"(%|k\b|M\b)?(?![\w.]*\.\d)(?!\d)"
)


def prose(text: str) -> str:
    """``text`` without the parts that are not stated numbers (module docstring)."""
    for pattern in _STRIP:
        text = pattern.sub(" ", text)
    return text


def stated_numbers(text: str):
    """(token, value, significant digits) of every checked number of a page's ``text``."""
    for m in NUMBER.finditer(prose(text)):
        token, suffix = m.group(1), m.group(2) or ""
        digits = token.replace(",", "")
        if "." not in digits and "e" not in digits and not suffix and len(digits) < 2:
            continue  # a single digit: structure, not a measurement
        mantissa = digits.split("e")[0]
        sig = len(mantissa.replace(".", "").lstrip("0")) or 1
        value = float(digits)
        value *= {"%": 0.01, "k": 1e3, "M": 1e6}.get(suffix, 1.0)
        yield token + suffix, value, sig


def _rounded(v: float, sig: int) -> float:
    return float(f"{v:.{sig}g}")


def backed_by(values, value: float, sig: int) -> bool:
    """Whether some number of ``values`` prints as ``value`` with ``sig`` significant digits
    (a percentage is also backed by its percent value)."""
    target = _rounded(value, sig)
    for v in values:
        if v != 0 and (
            _rounded(v, sig) == target or _rounded(100 * v, sig) == _rounded(100 * value, sig)
        ):
            return True
        if v == 0 and value == 0:
            return True
    return False


def record_numbers_by_name(root: Path = RESULTS) -> dict[str, list[float]]:
    """Every number of each record under ``root``, by name: values and provenance (whose config
    holds the settings a page may state)."""
    out = {}
    for name, record in records.load_all(root).items():
        found = set(records.numbers(record.get("values")))
        found.update(records.numbers((record.get("provenance") or {}).get("config")))
        out[name] = sorted(found)
    return out


def all_record_numbers(root: Path = RESULTS) -> list[float]:
    """Every number of every record under ``root``."""
    return sorted({v for found in record_numbers_by_name(root).values() for v in found})


def unbacked(text: str, values) -> list[str]:
    return [tok for tok, value, sig in stated_numbers(text) if not backed_by(values, value, sig)]


def _macros():
    """docs/macros.py (not a package: loaded from its path, as mkdocs-macros loads it)."""
    spec = importlib.util.spec_from_file_location("doc_macros", REPO / "docs" / "macros.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


_M = _macros()
_VARS, _NAMED = "|".join(_M.RECORD_VARIABLES), "|".join(_M.RECORD_MACROS)
_READS = re.compile(rf"\b(?:{_VARS})\.(\w+)|\b(?:{_NAMED})\(\s*[\"'](\w+)[\"']")
_SET = re.compile(rf"\{{%-?\s*set\s+(\w+)\s*=\s*(?:{_VARS})\.(\w+)")


def paragraphs(text: str):
    """(paragraph, names of the records it reads) of a page's ``text`` (module docstring)."""
    text = _STRIP[0].sub(" ", text)  # fenced code first: its blank lines do not split prose
    aliases = dict(_SET.findall(text))
    for para in re.split(r"\n[ \t]*\n", text):
        reads = {a or b for a, b in _READS.findall(para)}
        for macro in re.findall(r"\{\{.*?\}\}|\{%.*?%\}", para, re.S):
            reads.update(name for var, name in aliases.items() if re.search(rf"\b{var}\.", macro))
        yield para, reads


def unbacked_on_page(text: str, by_name: dict[str, list[float]]) -> list[str]:
    """The numbers of ``text`` that neither the constants nor the records of their own
    paragraph back (a missing record backs nothing)."""
    constants = by_name.get("constants", [])
    missing = []
    for para, reads in paragraphs(text):
        values = sorted({*constants, *(v for n in reads for v in by_name.get(n, []))})
        missing += unbacked(para, values)
    return missing


@pytest.fixture(scope="module")
def by_name():
    return record_numbers_by_name()


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(REPO)))
def test_every_stated_number_comes_from_a_record_its_paragraph_reads(page, by_name):
    missing = unbacked_on_page(page.read_text(), by_name)
    assert not missing, (
        f"{page.relative_to(REPO)}: numbers that no record of their paragraph backs (write them "
        f"from a record with mkdocs-macros, or list a paper number or constant in "
        f"docs/results/constants.json): {missing[:40]}"
    )


def test_every_record_says_where_it_came_from():
    found = records.load_all(RESULTS)
    assert "constants" in found
    for name, record in found.items():
        assert record["name"] == name
        p = record["provenance"]
        assert p["command"], name
        if name in CITED:
            continue
        for key in ("git_commit", "date", "versions", "machine"):
            assert p.get(key), (name, key)
        assert p["machine"]["cores"] >= 1 and p["versions"]["jax"], name
        if "config" in p:
            assert re.fullmatch(r"[0-9a-f]{16}", p["config_hash"]), name


def test_the_check_catches_a_hand_typed_number(tmp_path):
    """The scan must see numbers in prose and tables, and only there: a page that types a
    measured number fails, one that reads it through a macro (or shows it in code) passes."""
    records.write("probe", {"cost": 7.9734e-05, "seeds": 20}, command="test", root=tmp_path)
    values = all_record_numbers(tmp_path)
    assert unbacked("PGSD ends at 7.97e-5 over 20 seeds.", values) == []
    assert unbacked("PGSD ends at 8.1e-5 (20 seeds) | 336 s |", values) == ["8.1e-5", "336"]
    assert unbacked("ends at {{ rec.probe.cost | num }}; run `pgsd run --seeds 64`", values) == []
    assert unbacked("```text\ncost 1.234\n```\nFig. 4, H = 5, jax 0.10.2", values) == []
    assert unbacked("75.9% of trials; 1.5k steps/s", [0.759, 1512.0]) == []
    assert unbacked("6.2k -> 15.7k", [6221.0]) == ["15.7k"]


def test_a_number_counts_only_against_the_records_its_paragraph_reads(tmp_path):
    """A number another record happens to hold does not back a paragraph that never reads it;
    ``{% set v = rec.NAME %}`` earlier on the page counts as reading NAME where ``v.`` is used;
    fenced code with blank lines inside does not split a paragraph."""
    records.write("arm", {"cost": 7.9734e-05}, command="test", root=tmp_path)
    records.write("car", {"steps_per_s": 418.2, "seeds": 10}, command="test", root=tmp_path)
    by_name = record_numbers_by_name(tmp_path)
    by_name["constants"] = [100.0]
    page = (
        "The arm ends at {{ rec.arm.cost | num }} (7.97e-5), at 100 Hz.\n\n"
        "The car runs 418 control steps/s.\n\n"
        "{% set c = rec.car %}Made by {{ command('arm') }}.\n\n"
        "At {{ c.seeds }} seeds: 418 steps/s; the arm 7.97e-5.\n\n"
        "```text\nrun 1.25\n\n418\n```\nAnd 12.5 here.\n"
    )
    assert unbacked_on_page(page, by_name) == ["418", "7.97e-5", "12.5"]
    assert [sorted(reads) for _, reads in paragraphs(page)] == [
        ["arm"],
        [],
        ["arm", "car"],
        ["car"],
        [],
    ]


def test_records_write_json_with_nan_as_null_and_refuse_bad_names(tmp_path):
    path = records.write("r", {"x": float("nan"), "y": [1.5, math.inf]}, command="c", root=tmp_path)
    data = json.loads(path.read_text())
    assert data["values"] == {"x": None, "y": [1.5, None]}
    with pytest.raises(ValueError, match="record: expected a name"):
        records.write("../x", {}, command="c", root=tmp_path)


def _fake_run(tmp_path):
    """A finished run written by hand: 3 seeds x 40 steps of two methods, seed 2 of 'b'
    diverged, and the meta.json fields run_summary reads."""
    from pgsd_jax import files

    rng = np.random.default_rng(0)
    a = rng.uniform(0.5, 1.5, (3, 40)) * np.linspace(1.0, 0.1, 40)
    b = rng.uniform(0.5, 1.5, (3, 40))
    files.save_npz(tmp_path / "results.npz", {
        "a_cost": a, "a_diverged": np.zeros(3, bool), "b_cost": b,
        "b_diverged": np.array([False, False, True]), "pd_eval_cost": np.array([2.0, 2.2, 2.4]),
    })  # fmt: skip
    meta = {"config": {"steps": 40, "seeds": 3, "methods": ["a", "b"], "env": {},
                       "method": {"a": {"alpha": 0.1}, "b": {"alpha": 0.2}}},
            "wall_time_s": {"a": 1.0, "b": 2.0}, "n_params": {"a": 4, "b": 4},
            "update_time_ms": {"a": 0.1, "b": 0.2},
            "steps_per_update": {"a": 5, "b": 5}}  # fmt: skip
    (tmp_path / "meta.json").write_text(json.dumps(meta))
    return a, b


def test_run_summary_and_windows_are_the_hand_computed_means_over_the_live_seeds(tmp_path):
    import scipy.stats as st

    a, b = _fake_run(tmp_path)
    values = records.run_summary(tmp_path, last=10)
    for name, cost, live in (("a", a, [0, 1, 2]), ("b", b, [0, 1])):
        final = cost[live, -10:].mean(axis=1)
        half = st.t.ppf(0.975, len(live) - 1) * final.std(ddof=1) / np.sqrt(len(live))
        got = values["methods"][name]["final"]
        np.testing.assert_allclose(got, [final.mean(), final.mean() - half, final.mean() + half])
    assert values["methods"]["b"]["diverged"] == 1 and values["methods"]["a"]["diverged"] == 0
    assert values["pd"][0] == pytest.approx(2.2)
    spans = records.windows(tmp_path, {"early": (0, 8), "late": (30, 40)})
    assert spans["a"]["early"][0] == pytest.approx(a[:, :8].mean())
    assert spans["b"]["late"][0] == pytest.approx(b[:2, 30:].mean())


def test_provenance_names_a_script_as_a_reader_runs_it(monkeypatch):
    """A record written by a script says ``python scripts/NAME.py ...`` (runnable from the
    repository's root), the console command ``pgsd``, a module ``python -m MODULE``."""
    script = types.ModuleType("__main__")  # a script: no module spec
    monkeypatch.setitem(sys.modules, "__main__", script)
    monkeypatch.setattr(sys, "argv", [str(REPO / "scripts" / "time_suite.py"), "--out", "x"])
    assert provenance.stamp()["command"] == "python scripts/time_suite.py --out x"
    monkeypatch.setattr(sys, "argv", ["/elsewhere/probe.py"])
    assert provenance.program() == "python probe.py"
    script.__spec__ = types.SimpleNamespace(name="pgsd_jax.cli.__main__")
    assert provenance.program() == "pgsd"
    script.__spec__ = types.SimpleNamespace(name="examples.gym_reacher")
    assert provenance.program() == "python -m examples.gym_reacher"


def test_the_suite_record_sums_each_files_durations(monkeypatch):
    """scripts/time_suite.py's slowest files: pytest's --durations lines summed per file
    (setup, call and teardown), longest first, other lines ignored."""
    monkeypatch.syspath_prepend(str(REPO / "scripts"))
    import time_suite

    report = (
        "12.50s call     tests/test_a.py::test_one[x-1]\n"
        "3.30s setup    tests/test_b.py::test_two\n"
        "2.00s call     tests/test_b.py::test_two\n"
        "1.00s teardown tests/test_a.py::test_three\n"
        "0.50s call     tests/test_c.py::TestK::test_four\n"
        "(12 durations < 0.005s hidden.  Use -vv to show these durations.)\n"
        "765 passed, 1 skipped in 250.00s\n"
    )
    assert time_suite.slowest_files(report) == {
        "tests/test_a.py": 13.5, "tests/test_b.py": 5.3, "tests/test_c.py": 0.5
    }  # fmt: skip
    assert list(time_suite.slowest_files(report, most=1)) == ["tests/test_a.py"]


def test_the_macros_read_as_record_reads_are_those_that_take_a_record_name():
    """tests/test_records.py counts a paragraph's reads by docs/macros.py's RECORD_MACROS: every
    macro ``define_env`` registers whose first parameter is a record's ``name`` is one."""
    registered = {}

    class Env:  # the part of mkdocs-macros' env object define_env uses
        variables: dict = {}

        @staticmethod
        def filter(fn):
            return fn

        @staticmethod
        def macro(fn):
            registered[fn.__name__] = fn
            return fn

    _M.define_env(Env)
    named = {
        n for n, fn in registered.items() if next(iter(inspect.signature(fn).parameters)) == "name"
    }
    assert named == set(_M.RECORD_MACROS)
    assert set(_M.RECORD_VARIABLES) <= set(Env.variables)

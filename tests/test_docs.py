"""The README and the docs pages say what the code does: their code blocks run.

- Every ```python block of README.md and docs/**/*.md runs; the blocks of one page run in order
  in one namespace (one test per page, marked slow when the page builds an MJX task).
- Every `pgsd ...` command line of a ```bash / ```console / ```sh block parses with the
  command's argument parser; for run, compare, tune and suggest-s its config is also loaded and
  validated (nothing compiles). Usage synopses with placeholders belong in ```text blocks.
- An HTML comment on the line right before a block changes it:
      <!-- doctest: skip -->                       the block is not run or parsed
      <!-- doctest: replace "OLD" "NEW" ... -->    textual substitutions applied first
      <!-- doctest: output "TEXT" ... -->           what the page says the block prints: each
                                                   TEXT must appear in the block's output
- The README stays a front page (at most 150 lines) and `mkdocs build --strict` passes.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib.util
import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import jinja2
import pytest
from conftest import HIDE_WARP, JOBS, background

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"
PAGES = [README, *sorted((REPO / "docs").rglob("*.md"))]
README_MAX_LINES = 150

SHELL = {"bash", "console", "sh", "shell"}
FENCE = re.compile(r"^(?P<indent>\s*)(?P<fence>`{3,}|~{3,})\s*(?P<lang>[\w+-]*)")
DIRECTIVE = re.compile(r"^\s*<!--\s*doctest:\s*(?P<body>.*?)\s*-->\s*$")
QUOTED = re.compile(r'"((?:[^"\\]|\\.)*)"')
# A page whose Python builds an MJX task compiles for tens of seconds: mark it slow.
MJX_TASK = re.compile(
    r"\benvs\.(arm|car|quadruped)\b|from\s+envs\s+import\s+[^\n]*\b(arm|car|quadruped)\b"
    r"|envs\.load\(\s*['\"](arm|car|quadruped)['\"]"
)
# A page whose Python runs a learner (a learning curve, however short) is slow too.
LEARNS = re.compile(r"make_learner\(|AskTell\(|TraceUpdater\(|\.advance\(|register_brax\(")
# Commands whose config (positional, default configs/arm.toml) is loaded and validated.
CONFIG_COMMANDS = {
    "run",
    "compare",
    "tune",
    "suggest-s",
    "theorem1",
    "s-robustness",
    "varied-systems",
    "native-vs-mjx",
}
# Placeholders of a usage synopsis: such lines belong in ```text blocks.
SYNOPSIS = re.compile(r"\.\.\.|\[[A-Z-]+\]|\bSWEEP\.toml\b|(?<![\w/.-])DIR\b|\bCONFIG\b")


@dataclasses.dataclass
class Block:
    page: Path
    line: int  # 1-based line of the first code line
    lang: str
    code: str
    skip: bool = False
    output: tuple[str, ...] = ()  # what the page says it prints


def _unescape(text: str) -> str:
    return re.sub(r"\\(.)", r"\1", text)


def _directives(lines: list[str], fence_index: int):
    """(skip, replace pairs, where, expected outputs) from the comment lines right above line
    ``fence_index``."""
    skip, pairs, output = False, [], []
    i = fence_index - 1
    where = ""
    while i >= 0 and (m := DIRECTIVE.match(lines[i])):
        where = f"line {i + 1}"
        body = m["body"]
        if body == "skip":
            skip = True
        elif body.startswith("replace"):
            strings = [_unescape(s) for s in QUOTED.findall(body[len("replace") :])]
            if not strings or len(strings) % 2:
                raise ValueError(f'{where}: replace needs "OLD" "NEW" pairs, got {body!r}')
            pairs[:0] = list(zip(strings[::2], strings[1::2], strict=True))
        elif body.startswith("output"):
            strings = [_unescape(s) for s in QUOTED.findall(body[len("output") :])]
            if not strings:
                raise ValueError(f'{where}: output needs "TEXT" strings, got {body!r}')
            output[:0] = strings
        else:
            raise ValueError(
                f"{where}: unknown doctest directive {body!r} (skip, replace or output)"
            )
        i -= 1
    return skip, pairs, where, tuple(output)


def blocks(page: Path) -> list[Block]:
    """The fenced code blocks of a Markdown page, with their doctest directives applied."""
    lines = page.read_text().splitlines()
    out, i = [], 0
    while i < len(lines):
        m = FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        indent, fence, lang = len(m["indent"]), m["fence"], m["lang"].lower()
        try:
            skip, pairs, where, output = _directives(lines, i)
        except ValueError as err:
            raise ValueError(f"{page.relative_to(REPO)}:{err}") from None
        j = i + 1
        while j < len(lines) and not (
            lines[j].strip().startswith(fence[0] * len(fence))
            and lines[j].strip().strip(fence[0]) == ""
        ):
            j += 1
        body = [line[indent:] if line[:indent].strip() == "" else line for line in lines[i + 1 : j]]
        code = "\n".join(body) + "\n"
        for old, new in pairs:
            if old not in code:
                raise ValueError(
                    f"{page.relative_to(REPO)}:{where}: replace {old!r}: not in the block below"
                )
            code = code.replace(old, new)
        out.append(Block(page, i + 2, lang, code, skip, output))
        i = j + 1
    return out


def _page_id(page: Path) -> str:
    return str(page.relative_to(REPO))


def _python_pages():
    params = []
    for page in PAGES:
        try:
            code = "".join(b.code for b in blocks(page) if b.lang == "python" and not b.skip)
        except ValueError:  # a malformed directive: the page's test reports it
            code = "broken"
        if not code:
            continue
        marks = [pytest.mark.slow] if MJX_TASK.search(code) or LEARNS.search(code) else []
        params.append(pytest.param(page, marks=marks, id=_page_id(page)))
    return params


def _shell_pages():
    params = []
    for page in PAGES:
        try:
            has_shell = any(b.lang in SHELL and not b.skip for b in blocks(page))
        except ValueError:  # a malformed directive: the page's test reports it
            has_shell = True
        if has_shell:
            params.append(pytest.param(page, id=_page_id(page)))
    return params


# ---------------------------------------------------------------------------------------------
# python blocks


# Runs pages' blocks, each page in order in one fresh module, all the pages of one lane (the
# slow pages, or the others) in one process of its own: what a page defines stays in its module,
# and what the pages register or set (an estimator, a JAX flag) does not leak into the other
# tests; the pages of a lane share the process's start-up and its compiled programs (measured
# here: six slow pages in six processes paid the 2.5 s import each). A page that raises is
# reported with its traceback and the lane goes on with the next page.
RUNNER = """
import contextlib, io, json, sys, traceback, types
results = {}
for name, page_blocks in json.load(open(sys.argv[1])):
    page = types.ModuleType("doc_page")
    sys.modules[page.__name__] = page
    printed, error = [], None
    for path, line, code in page_blocks:
        out = io.StringIO()
        try:
            with contextlib.redirect_stdout(out):
                # compiled under the page's path at the page's line numbers: tracebacks point there
                code = compile("\\n" * (line - 1) + code, path, "exec", dont_inherit=True)
                exec(code, page.__dict__)
        except Exception:
            error = traceback.format_exc()
        printed.append(out.getvalue())
        sys.stdout.write(out.getvalue())
        if error:
            break
    results[name] = {"printed": printed, "error": error}
json.dump(results, open(sys.argv[2], "w"))
"""


def _is_slow(param) -> bool:
    return any(mark.name == "slow" for mark in param.marks)


def _lane_job(slow: bool):
    """The background job (tests/conftest.py) that runs the python blocks of every page of one
    lane (slow or not)."""

    def make(directory: Path):
        pages = [p.values[0] for p in _python_pages() if _is_slow(p) == slow]
        code = [
            (
                _page_id(page),
                [
                    (str(page), b.line, b.code)
                    for b in blocks(page)
                    if b.lang == "python" and not b.skip
                ],
            )
            for page in pages
        ]
        spec = directory / "blocks.json"
        spec.write_text(json.dumps(code))
        env = {**os.environ, "MPLBACKEND": "Agg"}
        printed = directory / "printed.json"
        return [
            (
                [sys.executable, "-c", HIDE_WARP + RUNNER, str(spec), str(printed)],
                {"cwd": REPO, "env": env},
            )
        ]

    return make


def _start_pages(items):
    for slow in sorted({item.get_closest_marker("slow") is not None for item in items}):
        JOBS.submit(("docs", slow), _lane_job(slow))


@background(_start_pages)  # each lane's process runs beside the other tests
@pytest.mark.parametrize("page", _python_pages())
def test_python_blocks_run(page, request):
    slow = request.node.get_closest_marker("slow") is not None
    (result,) = JOBS.result(("docs", slow), _lane_job(slow))
    name = _page_id(page)
    assert result.returncode == 0, (
        f"{name}: its lane's process failed\n{result.stdout[-2000:]}{result.stderr[-6000:]}"
    )
    out = json.loads(Path(result.args[-1]).read_text())[name]
    assert out["error"] is None, f"{name}: a python block failed\n{out['error'][-6000:]}"
    ran = [b for b in blocks(page) if b.lang == "python" and not b.skip]
    assert len(out["printed"]) == len(ran)
    for block, printed in zip(ran, out["printed"], strict=True):
        for text in block.output:  # what the page says the block prints
            assert text in printed, f"{name}:{block.line}: expected {text!r} in {printed!r}"


# ---------------------------------------------------------------------------------------------
# shell blocks: pgsd command lines


def _logical_lines(block: Block) -> list[tuple[int, str]]:
    """(line number, text) of each command: continuations joined, console prompts stripped."""
    out, pending, start = [], "", 0
    for offset, raw in enumerate(block.code.splitlines()):
        line = raw.rstrip()
        if block.lang == "console":
            if not pending and not line.startswith(("$ ", "> ")):
                continue  # output of the previous command
            if not pending:
                line = line[2:]
        if not pending:
            start = block.line + offset
        if line.endswith("\\"):
            pending += line[:-1] + " "
            continue
        out.append((start, pending + line))
        pending = ""
    if pending:
        out.append((start, pending))
    return out


def _commands(text: str) -> list[list[str]]:
    """The simple commands of a shell line (split at ;, &&, ||, |, &), comments dropped."""
    lex = shlex.shlex(text, posix=True, punctuation_chars=True)
    lex.whitespace_split = True
    lex.commenters = "#"
    commands, current = [], []
    for token in lex:
        if token and set(token) <= set("();<>|&"):
            commands.append(current)
            current = []
        else:
            current.append(token)
    commands.append(current)
    out = []
    for cmd in commands:
        while cmd and re.match(r"^[A-Za-z_][A-Za-z0-9_]*=", cmd[0]):
            cmd = cmd[1:]  # VAR=value prefixes
        if cmd:
            out.append(cmd)
    return out


def _pgsd_argv(cmd: list[str]) -> list[str] | None:
    """The arguments after `pgsd` (or `.venv/bin/pgsd`, `python -m pgsd_jax.cli`), else None."""
    if cmd[0] == "pgsd" or cmd[0].endswith("/pgsd"):
        return cmd[1:]
    if Path(cmd[0]).name.startswith("python") and cmd[1:3] == ["-m", "pgsd_jax.cli"]:
        return cmd[3:]
    return None


def _script(cmd: list[str]) -> str | None:
    """The script of `python scripts/x.py ...`, else None."""
    if Path(cmd[0]).name.startswith("python") and len(cmd) > 1 and cmd[1].endswith(".py"):
        return cmd[1]
    return None


def _config_overrides(args) -> list[str]:
    """The --set overrides of a parsed command, plus what `pgsd run` turns into overrides."""
    overrides = list(getattr(args, "set", None) or [])
    if getattr(args, "command", None) == "run":
        if args.seeds is not None:
            overrides.append(f"seeds={args.seeds}")
        if args.steps is not None:
            overrides.append(f"steps={args.steps}")
        if args.methods is not None:
            names = [m.strip() for m in args.methods.split(",") if m.strip()]
            overrides.append("methods=[" + ", ".join(f'"{m}"' for m in names) + "]")
    return overrides


@pytest.mark.parametrize("page", _shell_pages())
def test_pgsd_command_lines_parse(page, capsys):
    from pgsd_jax.cli import build_parser
    from pgsd_jax.experiments import config

    parser = build_parser()
    for block in blocks(page):
        if block.lang not in SHELL or block.skip:
            continue
        for line_no, text in _logical_lines(block):
            where = f"{_page_id(page)}:{line_no}: {text.strip()}"
            for cmd in _commands(text):
                script = _script(cmd)
                if script is not None:
                    assert (REPO / script).is_file(), f"{where}: no such script {script}"
                argv = _pgsd_argv(cmd)
                if argv is None:
                    continue
                assert not SYNOPSIS.search(" ".join(argv)), (
                    f"{where}: a usage synopsis with placeholders; put it in a ```text block"
                )
                try:
                    args = parser.parse_args(argv)
                except SystemExit as err:
                    message = capsys.readouterr().err.strip()
                    pytest.fail(f"{where}: the pgsd parser refused it (exit {err.code}): {message}")
                command = getattr(args, "command", None) or argv[0]
                if command in CONFIG_COMMANDS:
                    path = Path(args.config) if args.config else REPO / "configs" / "arm.toml"
                    path = path if path.is_absolute() else REPO / path
                    try:
                        config.load(path, tuple(_config_overrides(args)))
                    except ValueError as err:
                        pytest.fail(f"{where}: config does not validate: {err}")
                elif command == "sweep":
                    sweep = Path(args.sweep)
                    assert (sweep if sweep.is_absolute() else REPO / sweep).is_file(), (
                        f"{where}: no such sweep file {args.sweep}"
                    )


# ---------------------------------------------------------------------------------------------
# the pages as a whole


def test_doctest_directives_are_well_formed():
    for page in PAGES:
        for block in blocks(page):  # raises on unknown directives and stale replacements
            assert block.lang or block.skip or not block.code.strip(), (
                f"{_page_id(page)}:{block.line}: a code block without a language "
                "(python, bash, console, text, toml, ...)"
            )


@functools.cache
def _jinja():
    """docs/macros.py's variables, filters and macros in a strict Jinja environment."""
    spec = importlib.util.spec_from_file_location("doc_macros", REPO / "docs" / "macros.py")
    macros = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(macros)
    jenv = jinja2.Environment(undefined=jinja2.StrictUndefined)

    class Env:  # the part of mkdocs-macros' env object define_env uses
        variables = jenv.globals

        @staticmethod
        def filter(fn):
            jenv.filters[fn.__name__] = fn
            return fn

        @staticmethod
        def macro(fn):
            jenv.globals[fn.__name__] = fn
            return fn

    macros.define_env(Env)
    return jenv


def rendered(page: Path) -> str:
    """``page`` as mkdocs-macros renders it (a section guarded by ``{% if rec.NAME is defined
    %}`` shows only where record NAME exists)."""
    return _jinja().from_string(page.read_text()).render()


def test_images_exist():
    image = re.compile(r"!\[[^\]]*\]\(([^)\s]+)")
    for page in PAGES:
        for target in image.findall(rendered(page)):
            if "://" in target:
                continue
            assert (page.parent / target).is_file(), f"{_page_id(page)}: no such image {target}"


def test_readme_length():
    n = len(README.read_text().splitlines())
    assert n <= README_MAX_LINES, (
        f"README.md has {n} lines (at most {README_MAX_LINES}): move text into docs/"
    )


MKDOCS = "from mkdocs.__main__ import cli\ncli()\n"  # `python -m mkdocs`


@pytest.mark.slow  # builds the whole site in a fresh mkdocs process
def test_mkdocs_build_strict(tmp_path):
    pytest.importorskip("mkdocs")
    pytest.importorskip("material")
    result = subprocess.run(
        [sys.executable, "-c", HIDE_WARP + MKDOCS, "build", "--strict", "--quiet"]
        + ["--config-file", str(REPO / "mkdocs.yml"), "--site-dir", str(tmp_path / "site")],
        cwd=REPO,
        capture_output=True,
        text=True,
        env={**os.environ, "NO_MKDOCS_2_WARNING": "1"},
    )
    assert result.returncode == 0, result.stdout + result.stderr

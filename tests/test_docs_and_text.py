"""What a user reads: the scene schema (`pyclog schema`, docs/schema.md), the docs' Python example,
and that no user-facing text cites the project's issues or paths outside the repository."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import tokenize
from pathlib import Path

import pytest

from pyclog import cli
from pyclog.hopper import config

REPO = Path(__file__).resolve().parent.parent
# 'issue 4', 'issue #4', '../shared', machine paths: none of these belongs in what a user reads
FORBIDDEN = re.compile(r"\bissues?\s*#?\d+|\.\./shared|/work/|/tmp/", re.IGNORECASE)


def all_keys():
    return [(s, k, f) for s, fields in config.SCHEMA.items() for k, f in fields.items()]


def test_every_schema_key_has_a_meaning():
    """A meaning is a phrase, not a unit: at least two words. Keys added without one fail here."""
    missing = [f"{s}.{k}" for s, k, f in all_keys() if len(f.doc.split()) < 2]
    assert not missing, f"SCHEMA keys without a meaning (Field doc=...): {missing}"


def test_pyclog_schema_prints_every_key_with_unit_range_default_and_meaning(capsys):
    assert cli.main(["schema"]) == 0
    text = capsys.readouterr().out
    for s, k, f in all_keys():
        block = text.split(f"{s}.{k}  (", 1)
        assert len(block) == 2, f"{s}.{k} is not listed"
        entry = block[1].split("\n", 2)
        assert entry[0].startswith("default "), entry[0]
        assert f.doc in entry[1]
        rng = config._range_text(f)
        if rng:
            assert rng in entry[0]
        if config.unit_of(f) and not isinstance(f.default, str):
            assert config.unit_of(f) in entry[0]
    assert cli.main(["schema", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["key"] for r in rows] == [f"{s}.{k}" for s, k, _ in all_keys()]
    assert config.unit_of(config.SCHEMA["material"]["young"]) == "Pa"
    assert config.unit_of(config.SCHEMA["hopper"]["outlet"]) == "m"


def rendered_tables(text: str) -> list[list[str]]:
    """The rows of every Markdown table in text as a renderer sees them: [cell text, ...] per row."""
    from markdown_it import MarkdownIt

    rows, row, inline = [], None, False
    for t in MarkdownIt("commonmark").enable("table").parse(text):
        if t.type == "tr_open":
            row = []
        elif t.type == "tr_close":
            rows.append(row)
        elif t.type in ("td_open", "th_open"):
            row.append("")
            inline = True
        elif t.type == "inline" and inline:
            row[-1] = "".join(c.content for c in t.children or [])
            inline = False
    return rows


def test_docs_schema_md_is_generated_from_schema_and_renders_every_cell_in_its_column():
    """Rendered (markdown-it, GitHub's table rules), every row has the header's five columns with the
    key's own unit, range, default and meaning: a bare | in a cell would split it, and the renderer
    drops the cells past the fifth."""
    from pyclog.hopper.schema_doc import COLUMNS, schema_markdown

    text = (REPO / "docs" / "schema.md").read_text()
    assert text.strip() == schema_markdown().strip(), "docs/schema.md is out of date: `pyclog schema --markdown > docs/schema.md`"
    rows = rendered_tables(text)
    body = [r for r in rows if r != list(COLUMNS)]
    assert len(rows) - len(body) == len({r["key"].split(".")[0] for r in config.schema_rows()})  # a header per section
    assert all(len(r) == len(COLUMNS) for r in rows)
    want = [[r["key"], r["unit"], r["range"], r["default"], r["meaning"]] for r in config.schema_rows()]
    assert body == want
    assert any(" | " in r[2] for r in want)  # choice ranges with a bar: the case that broke the tables


def test_the_api_example_of_the_docs_runs(tmp_path, monkeypatch, device):
    """Every ```python block of docs/api.md, in order, in one namespace (it ends with its own assert)."""
    text = (REPO / "docs" / "api.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    assert len(blocks) >= 3
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    for k, code in enumerate(blocks):
        exec(compile(code, f"docs/api.md block {k + 1}", "exec"), namespace)  # noqa: S102
    assert 0 < namespace["left"] <= len(namespace["positions"])


def _python_strings(path: Path) -> list[tuple[int, str]]:
    """String literals (docstrings, messages, help) of a Python file; comments are for developers."""
    out = []
    with path.open("rb") as fh:
        for tok in tokenize.tokenize(fh.readline):
            if tok.type == tokenize.STRING or tok.type == getattr(tokenize, "FSTRING_MIDDLE", -1):
                out.append((tok.start[0], tok.string))
    return out


def _user_facing_texts():
    """(where, text) for README, docs, the validation and data READMEs, the strings of pyclog's
    modules, the validation scripts, and the --help of every command."""
    texts = []
    md = [REPO / "README.md", *sorted((REPO / "docs").rglob("*.md")), *sorted((REPO / "validation").rglob("*.md")),
          *sorted((REPO / "data").rglob("*.md")), REPO / "LICENSE"]
    texts += [(str(p.relative_to(REPO)), p.read_text()) for p in md]
    # the committed results (their stored scene texts name the file a scene came from)
    texts += [(str(p.relative_to(REPO)), p.read_text()) for p in
              sorted((REPO / "docs").rglob("*.json")) + sorted((REPO / "validation").rglob("*.json"))]
    for p in sorted((REPO / "pyclog").rglob("*.py")) + sorted((REPO / "validation").rglob("*.py")):
        texts += [(f"{p.relative_to(REPO)}:{line}", s) for line, s in _python_strings(p)]
    return texts


def test_no_user_facing_text_cites_an_issue_or_an_outside_path():
    bad = [(where, m.group(0)) for where, text in _user_facing_texts() for m in FORBIDDEN.finditer(text)]
    assert not bad, f"user-facing text citing issues or outside paths: {bad[:20]}"


@pytest.mark.parametrize("command", [[], ["run"], ["campaign"], ["schema"], ["presets"], ["bench"], ["devices"],
                                     ["analyze"], ["validate"], ["tradeoff"]])
def test_help_texts_cite_no_issue_or_outside_path(command):
    out = subprocess.run([sys.executable, "-m", "pyclog.cli", *command, "--help"], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip()
    assert not FORBIDDEN.search(out.stdout), FORBIDDEN.search(out.stdout).group(0)


def test_the_forbidden_pattern_catches_what_it_should():
    for text in ("see issue 6", "Issue #12", "issues 2 and 3", "../shared/paper", "/work/main/x", "/tmp/out"):
        assert FORBIDDEN.search(text), text
    for text in ("an issue with the step", "docs/model.md", "pyclog-output/seed1"):
        assert not FORBIDDEN.search(text), text

"""The README and docs/ point only at what exists: a file renamed or moved without its docs
fails here, not in a newcomer's hands.  Also: the README stays a front door (at most
MAX_README_LINES lines), its Python example runs, and no comment or doc cites a tracker
issue number, which means nothing to a reader of the code."""

from __future__ import annotations

import argparse
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = [README, *sorted((ROOT / "docs").glob("*.md"))]
MAX_README_LINES = 220
#: top-level folders whose paths the docs name repo-relative (``out/`` is made by a run)
TRACKED = ("renderer", "sim", "machine_models", "experiments", "tests", "docs", "data")
FENCE = re.compile(r"^```(\w*)\n(.*?)^```", re.M | re.S)
LINK = re.compile(r"\]\(([^)\s]+)\)")
SPAN = re.compile(r"`([^`]+)`")
PATHLIKE = re.compile(r"^[\w.-]+(/[\w.*-]+)*/?$")
FILE_NAME = re.compile(r"^[\w.-]+\.(py|json|toml|sh|c|ipynb|md|txt|gz)$|^[\w.-]+/$")


def _sections(text: str) -> dict[str, str]:
    """Each ``## heading``'s text, by heading."""
    parts = re.split(r"^## +(.+)$", text, flags=re.M)
    return dict(zip(parts[1::2], parts[2::2], strict=True))


def _links(doc: Path) -> list[str]:
    return [t for t in LINK.findall(doc.read_text())
            if not re.match(r"^(https?:|mailto:|#)", t)]


def _span_paths(doc: Path) -> list[str]:
    """Repo-relative paths named in inline code, e.g. `sim/overlap.py` or
    `tests/test_x.py::test_y` (the test id is dropped)."""
    text = FENCE.sub("", doc.read_text())
    out = []
    for span in SPAN.findall(text):
        for token in span.split():
            token = token.split("::")[0].rstrip(",;:.)")
            if "/" in token and PATHLIKE.match(token) and token.split("/")[0] in TRACKED:
                out.append(token)
    return out


def _layout_paths(doc: Path) -> list[str]:
    """The files of the README's layout block: a line starting with ``dir/`` opens that
    folder, and every file-like word (``name.py``, ``sub/``) on it or on the indented lines
    under it is a file in it."""
    layout = _sections(doc.read_text()).get("Layout", "")
    out, folder = [], None
    for _, block in FENCE.findall(layout):
        for line in block.splitlines():
            words = line.split()
            if words and not line.startswith(" ") and words[0].endswith("/"):
                folder = words[0]
                words = words[1:]
            out += [folder + w for w in words if folder and FILE_NAME.match(w)]
    return out


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.name)
def test_every_relative_link_names_a_file(doc):
    missing = [t for t in _links(doc) if not (doc.parent / t.split("#")[0]).exists()]
    assert not missing, f"{doc.name} links to files that do not exist: {missing}"


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.name)
def test_every_path_in_code_names_a_file(doc):
    missing = [t for t in _span_paths(doc) if not (ROOT / t).exists()]
    assert not missing, f"{doc.name} names files that do not exist: {missing}"


def test_the_layout_names_only_files_that_exist():
    paths = _layout_paths(README)
    assert len(paths) > 50  # the block was parsed, not skipped
    missing = [p for p in paths if not (ROOT / p).exists()]
    assert not missing, f"README's layout names files that do not exist: {missing}"


def test_readme_is_a_front_door():
    text = README.read_text()
    assert len(text.splitlines()) <= MAX_README_LINES
    first_screen = "\n".join(text.splitlines()[:60])
    for must in ("docs/tutorials/", "experiments/api.py", "make reproduce", "make test"):
        assert must in first_screen, must
    from experiments.cli import build_parser
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    missing = [c for c in sub.choices if not re.search(rf"`{re.escape(c)}[ `]", text)]
    assert not missing, f"README does not list the commands {missing}"


@pytest.mark.slow
def test_readme_python_example_runs(tmp_path, monkeypatch):
    blocks = [b for lang, b in FENCE.findall(README.read_text()) if lang == "python"]
    assert len(blocks) == 1
    monkeypatch.chdir(tmp_path)  # it may write files
    exec(compile(blocks[0], "README.md", "exec"), {})


def test_no_issue_numbers_in_code_or_docs():
    """A tracker's issue number is history: say what the code guards instead."""
    pattern = re.compile(r"issue [0-9]", re.I)
    files = [README, *(ROOT / "docs").rglob("*.md"), *(ROOT / "docs").rglob("*.ipynb"),
             *(p for top in ("renderer", "sim", "machine_models", "experiments", "tests")
               for p in (ROOT / top).rglob("*") if p.suffix in {".py", ".c", ".sh", ".toml"})]
    hits = [f"{p.relative_to(ROOT)}:{n}" for p in files
            for n, line in enumerate(p.read_text(errors="replace").splitlines(), 1)
            if pattern.search(line)]
    assert not hits, f"issue numbers in: {hits}"

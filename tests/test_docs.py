"""The documentation: a short README, links that resolve, every report reachable, a current reference."""

from __future__ import annotations

import dataclasses
import re
import shlex
from pathlib import Path
from typing import get_type_hints

import pytest

from missiond.cli import build_parser
from missiond.config.reference import configuration_markdown
from missiond.config.schema import MissionConfig

# [text](target) and ![alt](target); the target ends at whitespace or the closing parenthesis.
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
FENCE = re.compile(r"^```.*?^```", re.MULTILINE | re.DOTALL)
REPO = Path(__file__).resolve().parents[1]
PAGES = [REPO / "README.md", *sorted((REPO / "docs").rglob("*.md"))]


def relative_links(page: Path) -> list[str]:
    """The link targets of a Markdown page that point into the repository (code blocks left out)."""
    text = FENCE.sub("", page.read_text())
    targets = [match.group(1) for match in LINK.finditer(text)]
    return [t for t in targets if not re.match(r"^[a-z][a-z0-9+.-]*:|^#", t)]


def linked_files(page: Path) -> set[Path]:
    """The files a page links to, resolved against its folder (anchors dropped)."""
    return {(page.parent / target.split("#", 1)[0]).resolve() for target in relative_links(page)}


def test_docs_readme_is_a_short_guide(repo_root: Path) -> None:
    """The README stays a user's guide of about 350 lines: measurements live in docs/."""
    lines = (repo_root / "README.md").read_text().splitlines()
    assert len(lines) <= 380, f"README.md has {len(lines)} lines: move the detail into docs/"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(REPO)))
def test_docs_relative_links_resolve(page: Path) -> None:
    """Every relative link and image in the README and under docs/ names a file that exists."""
    missing = [t for t in relative_links(page) if not (page.parent / t.split("#", 1)[0]).exists()]
    assert missing == [], f"{page.relative_to(REPO)} links to missing files: {missing}"


def test_docs_every_report_is_two_clicks_from_the_readme(repo_root: Path) -> None:
    """The README links docs/index.md, which links every page and every figure under docs/."""
    index = repo_root / "docs" / "index.md"
    assert index.resolve() in linked_files(repo_root / "README.md")
    reachable = linked_files(repo_root / "README.md") | linked_files(index)
    docs = repo_root / "docs"
    pages = {p.resolve() for p in docs.rglob("*.md")} - {index.resolve()}
    figures = {p.resolve() for p in docs.rglob("*.png")}
    shown = set().union(*(linked_files(p) for p in pages | {index.resolve()}))
    assert sorted(pages - reachable) == [], "pages docs/index.md does not list"
    assert sorted(figures - shown) == [], "figures no page under docs/ shows"


def test_docs_configuration_reference_is_current(repo_root: Path) -> None:
    """docs/configuration.md is exactly the reference generated from the options classes."""
    path = repo_root / "docs" / "configuration.md"
    assert path.read_text() == configuration_markdown(), (
        "regenerate: .venv/bin/python -m missiond.config docs/configuration.md"
    )


def test_docs_configuration_reference_shows_every_doc() -> None:
    """Each option's `doc=` string appears in its own key's row, under its own table's heading."""
    sections = configuration_markdown().split("\n## `[")[1:]
    tables = {section.split("]`", 1)[0]: section.splitlines() for section in sections}
    for table in dataclasses.fields(MissionConfig):
        assert table.name in tables, table.name
        for item in dataclasses.fields(get_type_hints(MissionConfig)[table.name]):
            doc = " ".join(str(item.metadata.get("doc", "")).split()).replace("|", "\\|")
            rows = [line for line in tables[table.name] if line.startswith(f"| `{item.name}` |")]
            assert len(rows) == 1, f"{table.name}.{item.name}: {rows}"
            assert rows[0].endswith(f"| {doc} |"), f"{table.name}.{item.name}: {rows[0]}"


def shell_commands(page: Path, program: str) -> list[list[str]]:
    """The `program ...` command lines of a page's `sh` blocks, continuations joined, comments dropped."""
    commands = []
    for block in re.findall(r"^```sh\n(.*?)^```", page.read_text(), re.MULTILINE | re.DOTALL):
        for line in block.replace("\\\n", " ").splitlines():
            words = shlex.split(line, comments=True)
            if words and words[0] == program:
                commands.append(words[1:])
    return commands


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(REPO)))
def test_docs_missiond_commands_parse(page: Path) -> None:
    """Every `missiond ...` line in a shell block is one the CLI accepts: subcommand and options exist."""
    parser = build_parser()
    for words in shell_commands(page, "missiond"):
        try:
            parser.parse_args(words)
        except SystemExit:
            pytest.fail(f"{page.relative_to(REPO)}: missiond {shlex.join(words)}")

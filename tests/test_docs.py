"""The README front page and the Sphinx pages under docs/: their links, paths and includes resolve.

The docs build itself (``python -m sphinx -W -b html docs docs/_build/html``) runs in ``.ci/run``; these tests
need no Sphinx and also check what Sphinx does not see (README.md, repository paths in code spans).
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
DOCS_PAGES = sorted(path for path in DOCS.rglob("*.md") if "_build" not in path.parts)
# Outputs and placeholders that the text names but a clone does not hold.
OUTPUTS = {"docs/_build/html", "docs/_build"}
PLACEHOLDERS = {"NAME", "ENV", "ALGO", "DIR", "ENV_N", "SEED"}


def repository_paths(text: str) -> set[str]:
    """The repository paths a Markdown text names (``zoo_configs/tdmpcpc2.yml``, ``BENCHMARKS.md``, ...).

    Only paths under a top-level entry of the repository count: outputs, IDs and URLs do not, nor paths with
    a placeholder such as ``zoo_configs/NAME.yml``.
    """
    tops = {path.name for path in ROOT.iterdir() if not path.name.startswith(".")}
    found = {match.rstrip("/.,") for match in re.findall(r"(?<![\w/.:-])([\w.-]+/[\w./-]*|[\w-]+\.md)\b", text)}
    return {
        path
        for path in found
        if path.split("/")[0] in tops
        and path not in OUTPUTS
        and not PLACEHOLDERS & {part.split(".")[0] for part in path.split("/")}
    }


def _slug(heading: str) -> str:
    """GitHub's (and MyST's heading-anchor) slug of a heading."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return text.replace(" ", "-")


def _anchors(page: Path) -> set[str]:
    text = re.sub(r"```.*?```", "", page.read_text(), flags=re.S)  # no headings inside code blocks
    return {_slug(line.lstrip("#")) for line in text.splitlines() if re.match(r"#{1,6} ", line)}


def _links(text: str) -> list[str]:
    text = re.sub(r"```.*?```", "", text, flags=re.S)
    return [target for target in re.findall(r"\]\(([^)\s]+)\)", text) if not re.match(r"(https?|mailto):", target)]


# The front page and the top-level files that the docs include.
TOP_PAGES = [ROOT / name for name in ("README.md", "RESULTS.md", "BENCHMARKS.md", "CHANGELOG.md")]


@pytest.mark.parametrize("page", [*TOP_PAGES, *DOCS_PAGES], ids=lambda p: str(p.relative_to(ROOT)))
def test_markdown_links_resolve(page: Path) -> None:
    """Relative links point at files that exist, and #anchors at headings of the page they name."""
    broken = []
    for target in _links(page.read_text()):
        path, _, anchor = target.partition("#")
        resolved = (page.parent / path).resolve() if path else page
        if not resolved.exists():
            broken.append(target)
        elif anchor and resolved.suffix == ".md" and anchor not in _anchors(resolved):
            broken.append(target)
    assert broken == []


@pytest.mark.parametrize("page", DOCS_PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_docs_roles_and_includes_resolve(page: Path) -> None:
    """{doc} roles name pages of the site; {include} directives name files that exist."""
    text = page.read_text()
    broken = []
    for target in re.findall(r"\{doc\}`(?:[^`<]*<)?([^`>]+)>?`", text):
        resolved = (DOCS / target.lstrip("/")) if target.startswith("/") else (page.parent / target)
        if not resolved.with_suffix(".md").resolve().exists():
            broken.append(target)
    for target in re.findall(r"```\{include\} (\S+)", text):
        if not (page.parent / target).resolve().exists():
            broken.append(target)
    assert broken == []


def test_every_docs_page_is_in_a_toctree() -> None:
    index = (DOCS / "index.md").read_text()
    listed = {
        line.strip()
        for block in re.findall(r"```\{toctree\}(.*?)```", index, flags=re.S)
        for line in block.splitlines()
        if line.strip() and not line.strip().startswith(":")
    }
    pages = {str(page.relative_to(DOCS).with_suffix("")) for page in DOCS_PAGES} - {"index"}
    assert pages == listed


def test_readme_is_a_front_page() -> None:
    """README.md stays short, its test command is the one CI runs, and it links into the docs."""
    readme = (ROOT / "README.md").read_text()
    assert len(readme.encode()) <= 12 * 1024
    command = re.search(r"(python -m )?pytest[^`]*", readme).group(0).strip()
    assert command in (ROOT / ".ci" / "run").read_text()
    linked = {target.partition("#")[0] for target in _links(readme)}
    assert {
        "docs/getting_started.md",
        "docs/algorithms/index.md",
        "docs/environments/h1hand.md",
        "docs/compare.md",
        "RESULTS.md",
        "BENCHMARKS.md",
    } <= linked

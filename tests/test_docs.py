"""The guide's links: every relative link of README.md and docs/*.md names a file of the
repository, and an anchor into a Markdown file names one of its headings (as GitHub makes
anchors of them), so moving a section cannot leave a link behind."""

from __future__ import annotations

import re

import pytest

from helpers import REPO

LINK = re.compile(r"\]\(([^)\s]+)\)")
PAGES = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]


def anchors(path) -> set[str]:
    """GitHub's anchors of a Markdown file's headings: lower case, punctuation but '-' and '_'
    dropped, spaces as '-'."""
    heads = re.findall(r"^#+ (.+)$", path.read_text(), flags=re.M)
    return {re.sub(r"[^\w\- ]", "", h.strip().lower()).replace(" ", "-") for h in heads}


def test_anchors_are_githubs():
    assert len(LINK.findall((REPO / "README.md").read_text())) > 10
    assert anchors(REPO / "docs" / "performance.md") >= {
        "gradient-wrt-the-six-gains", "the-test-suites-times", "optunas-tpe-beside-the-tuner"}


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_every_relative_link_names_a_file_and_a_heading(page):
    links = [t for t in LINK.findall(page.read_text()) if not re.match(r"[a-z]+:", t)]
    for target in links:
        file, _, anchor = target.partition("#")
        path = (page.parent / file).resolve() if file else page
        assert path.exists(), f"{page.name}: {target}"
        if anchor:
            assert path.suffix == ".md" and anchor in anchors(path), f"{page.name}: {target}"

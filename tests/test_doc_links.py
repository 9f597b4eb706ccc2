"""Every link in the README and docs/ leads somewhere: a relative file exists, and an anchor
(`#...`, in the same page or another) names a heading of its page as GitHub renders it. The
results pages are long and point into themselves; a renamed heading broke links silently."""
from __future__ import annotations

import functools
import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PAGES = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")
HEADING = re.compile(r"^#{1,6} (.+?)\s*#*\s*$")
FENCE = re.compile(r"^\s*(```|~~~)")


def _prose(page: Path) -> list[str]:
    """The page's lines outside fenced code blocks."""
    lines, inside = [], False
    for line in page.read_text().splitlines():
        if FENCE.match(line):
            inside = not inside
        elif not inside:
            lines.append(line)
    return lines


def github_slug(title: str) -> str:
    """GitHub's heading anchor: lower case, markup and punctuation dropped, spaces to hyphens."""
    text = re.sub(r"`|\*\*|__", "", title).strip().lower()
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", text)  # a link in a heading keeps its text
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


@functools.cache
def anchors(page: Path) -> frozenset[str]:
    """The anchors of a page's headings; a repeated heading gets -1, -2, ... as on GitHub."""
    seen: dict[str, int] = {}
    out = set()
    for line in _prose(page):
        match = HEADING.match(line)
        if not match:
            continue
        slug = github_slug(match.group(1))
        count = seen.get(slug, 0)
        out.add(slug if count == 0 else f"{slug}-{count}")
        seen[slug] = count + 1
    return frozenset(out)


def _shown(path: Path) -> Path:
    return path.relative_to(REPO) if path.is_relative_to(REPO) else path


def broken_links(page: Path) -> list[str]:
    broken = []
    for line in _prose(page):
        # inline code may show link syntax as an example; it is not a link
        for target in LINK.findall(re.sub(r"`[^`]*`", "", line)):
            if re.match(r"[a-z]+:", target):  # http:, https:, mailto:
                continue
            path, _, anchor = target.partition("#")
            dest = (page.parent / path).resolve() if path else page
            if not dest.exists():
                broken.append(f"{target}: no file {_shown(dest)}")
            elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
                broken.append(f"{target}: no heading with that anchor in {_shown(dest)}")
    return broken


def test_the_slug_follows_github():
    assert github_slug("Cartpole-balance: the pole is one pixel wide (64 × 64, K = 3)") == (
        "cartpole-balance-the-pole-is-one-pixel-wide-64--64-k--3")
    assert github_slug("Why `dreamer`'s actor goes bang-bang") == "why-dreamers-actor-goes-bang-bang"
    assert github_slug("Open-loop prediction (Fig. 4)") == "open-loop-prediction-fig-4"


def test_a_broken_anchor_or_file_is_found_and_code_is_not_read(tmp_path):
    (tmp_path / "a.md").write_text(
        "# Top\n## Two words\n## Two words\n"
        "[ok](#two-words) [ok](#two-words-1) [ok](b.md#top) [bad](#nope) [bad](b.md#two-words)\n"
        "![bad](missing.png) `[not a link](#inline)`\n```\n[not a link](#in-code)\n```\n")
    (tmp_path / "b.md").write_text("# Top\n")
    assert [b.split(":")[0] for b in broken_links(tmp_path / "a.md")] == [
        "#nope", "b.md#two-words", "missing.png"]


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(REPO)))
def test_every_link_of_a_page_leads_somewhere(page):
    broken = broken_links(page)
    assert not broken, f"{page.relative_to(REPO)} has broken links:\n" + "\n".join(broken)

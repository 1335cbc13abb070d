"""The front door and the docs: every relative link of README.md and docs/*.md leads to a file of the
repository (and, with ``#anchor``, to a heading of that markdown file), the README stays short, names
the two commands and links every docs page.  No network: ``http(s)://`` links are allowed, not fetched."""

import re
from pathlib import Path

import pytest

REPOSITORY = Path(__file__).resolve().parents[1]
README = REPOSITORY / "README.md"
DOCS = sorted((REPOSITORY / "docs").glob("*.md"))
PAGES = [README, *DOCS]
#: The README's limit in bytes (issue 21: a short front door; the details live in docs/).
README_LIMIT = 12_000

_FENCE = re.compile(r"^ {0,3}(```|~~~).*?^ {0,3}\1[^\n]*$", re.S | re.M)
_CODE_SPAN = re.compile(r"(`+)(?!`).*?(?<!`)\1(?!`)", re.S)
#: ``[text](target)`` and ``![alt](target)``, with an optional "title" after the target.
_LINK = re.compile(r"!?\[(?P<text>[^\[\]]*)\]\(\s*<?(?P<target>[^)\s>]*)>?(?:\s+\"[^\"]*\")?\s*\)")
_HEADING = re.compile(r"^ {0,3}#{1,6}[ \t]+(?P<title>.*?)[ \t]*#*[ \t]*$", re.M)
_EXTERNAL = re.compile(r"^[a-z][a-z0-9+.-]*:", re.I)  # http:, https:, mailto:, ...


def _prose(text: str) -> str:
    """``text`` without fenced code blocks and with code spans emptied: what can hold a link."""
    text = _FENCE.sub("", text)
    return _CODE_SPAN.sub("``", text)


def links(text: str) -> list[str]:
    """The targets of the markdown links and images of ``text``, in order, outside code."""
    return [m.group("target") for m in _LINK.finditer(_prose(text))]


def slug(title: str) -> str:
    """GitHub's anchor of a heading: its text (links, code and emphasis marks removed), lower case,
    every character but letters, digits, ``_``, ``-`` and spaces dropped, spaces turned into ``-``."""
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", title)
    text = text.replace("`", "").replace("*", "")
    text = re.sub(r"(?<!\w)_|_(?!\w)", "", text)
    return re.sub(r"[^\w\- ]", "", text.strip().lower()).replace(" ", "-")


def anchors(text: str) -> set[str]:
    """Every heading's anchor in a markdown text; a repeated one gets ``-1``, ``-2``, ... as on GitHub."""
    seen: dict[str, int] = {}
    result = set()
    for m in _HEADING.finditer(_FENCE.sub("", text)):
        base = slug(m.group("title"))
        n = seen.get(base, 0)
        seen[base] = n + 1
        result.add(base if n == 0 else f"{base}-{n}")
    return result


def broken_links(page: Path, root: Path = REPOSITORY) -> list[str]:
    """Each link of ``page`` that does not resolve, with the reason; external links are not checked.

    A relative target must name an existing file (or folder) inside ``root``; an ``#anchor`` must be
    a heading of the markdown file it points to (``#anchor`` alone: of ``page`` itself)."""
    problems = []
    root = root.resolve()
    for target in links(page.read_text(encoding="utf-8")):
        if not target:
            problems.append("(empty): no target")
            continue
        if _EXTERNAL.match(target) or target.startswith("//"):
            continue
        path_part, _, anchor = target.partition("#")
        path = page if not path_part else (page.parent / path_part).resolve()
        if path_part and not path.is_relative_to(root):
            problems.append(f"{target}: outside the repository")
            continue
        if not path.exists():
            problems.append(f"{target}: no such file")
            continue
        if anchor:
            if path.suffix.lower() != ".md" or not path.is_file():
                problems.append(f"{target}: an anchor into a file that is not markdown")
            elif anchor not in anchors(path.read_text(encoding="utf-8")):
                problems.append(f"{target}: no heading #{anchor} in {path.name}")
    return problems


@pytest.mark.parametrize("page", PAGES, ids=[str(p.relative_to(REPOSITORY)) for p in PAGES])
def test_every_relative_link_resolves(page):
    assert broken_links(page) == []


def test_the_readme_is_short():
    size = README.stat().st_size
    assert size <= README_LIMIT, f"README.md is {size} bytes; at most {README_LIMIT}: move details to docs/"


def test_the_readme_names_the_two_commands():
    text = README.read_text(encoding="utf-8")
    for command in ("make test", "make reproduce"):
        assert command in text


def test_the_readme_links_every_docs_page():
    linked = {(README.parent / t.partition("#")[0]).resolve() for t in links(README.read_text(encoding="utf-8"))
              if t and not _EXTERNAL.match(t)}
    assert DOCS, "docs/ has no pages"
    missing = [p.name for p in DOCS if p.resolve() not in linked]
    assert missing == [], f"docs pages not linked from README.md: {missing}"


def test_the_checker_reports_broken_links(tmp_path):
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "other.md").write_text("# Other page\n\n## A section: with `code`\n")
    (tmp_path / "figure.png").write_bytes(b"")
    page = tmp_path / "docs" / "page.md"
    page.write_text(
        "# Page\n\n"
        "[good](other.md) [good anchor](other.md#a-section-with-code) [here](#page) ![img](../figure.png)\n"
        "[external](https://example.org/nothing-here) `[in code](missing.md)`\n\n"
        "```\n[in a fence](missing.md)\n```\n\n"
        "[gone](missing.md) [bad anchor](other.md#no-such-heading) ![gone image](figure.png)\n"
        "[outside](../../elsewhere.md) [anchor into an image](../figure.png#top) [self](#nowhere)\n")
    (tmp_path.parent / "elsewhere.md").write_text("# Elsewhere\n")
    assert broken_links(page, root=tmp_path) == [
        "missing.md: no such file",
        "other.md#no-such-heading: no heading #no-such-heading in other.md",
        "figure.png: no such file",
        "../../elsewhere.md: outside the repository",
        "../figure.png#top: an anchor into a file that is not markdown",
        "#nowhere: no heading #nowhere in page.md",
    ]


@pytest.mark.parametrize("title, expected", [
    ("The dynamic study: our choices", "the-dynamic-study-our-choices"),
    ("Beyond the thesis: clutter, unknown association, method 3",
     "beyond-the-thesis-clutter-unknown-association-method-3"),
    ("`make parameters`", "make-parameters"),
    ("The second study: when does negative information help?",
     "the-second-study-when-does-negative-information-help"),
    ("Run sets and resuming", "run-sets-and-resuming"),
])
def test_slug_is_githubs(title, expected):
    assert slug(title) == expected


def test_repeated_headings_get_numbered_anchors():
    assert anchors("# Notes\n\n## Notes\n\n```\n# not a heading\n```\n") == {"notes", "notes-1"}

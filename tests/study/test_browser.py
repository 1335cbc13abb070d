"""The summary and index pages as a reader gets them (the tiny thesis and dynamic sweeps of
``conftest``, each swept once per test run).

* The findings box is the first thing on each summary page, its sentences are the ones
  :mod:`fastslam_lite.study.answers` makes from the tables the page wrote (the README's come from the
  same function on the committed tables; ``make answers`` is run end to end on a copy), and no
  verdict table the sweeps wrote prints an interval or a p that contradicts its verdict (the same
  checks on the committed tables: ``tests/study/test_answers.py``, ``tests/analysis/test_verdicts.py``).
* In a real browser: headless Chromium (the distribution's package; ``.ci/run`` installs it where
  missing) loads each page from disk with the network off; every image must decode, no console
  error be logged and no request leave for the network; a screenshot of the first screen at 1,024 px
  is saved.  The real pages under ``reports/`` are loaded too where a reproduction has made them
  (their screenshots go to ``reports/<set>/machine/screenshots/``, which git ignores).  Without a
  Chromium these tests skip and say why.
"""


from __future__ import annotations

import re
import shutil
from pathlib import Path

import pandas as pd
import pytest
from browser import Browser, find_chromium

from fastslam_lite.analysis import verdicts
from fastslam_lite.study import answers

REPOSITORY = Path(__file__).resolve().parents[2]
CHROMIUM = find_chromium()
#: Every test here reads the tiny sweeps or drives a browser.
pytestmark = pytest.mark.slow
needs_chromium = pytest.mark.skipif(
    CHROMIUM is None, reason="no Chromium on the PATH (chromium, chromium-browser or google-chrome; set $CHROMIUM): "
                             "install the distribution's package, e.g. `apt-get install chromium`, as .ci/run does")


@pytest.fixture(scope="module")
def browser():
    if CHROMIUM is None:
        pytest.skip("no Chromium")
    with Browser(CHROMIUM) as b:
        yield b


def _check(browser, page: Path, shot: Path):
    report = browser.load(page, screenshot=shot, width=1024, height=768)
    assert report.console_errors == [], (page, report.console_errors)
    assert report.external_requests == [], (page, report.external_requests)
    assert report.broken_images == [], (page, report.broken_images)
    assert shot.stat().st_size > 10_000  # a first screen with something on it
    return report


@needs_chromium
def test_the_tiny_sweeps_pages_load_offline(browser, tiny_sweep, tiny_dynamic_sweep, tmp_path):
    (root, plan, _), (droot, _, code, _) = tiny_sweep, tiny_dynamic_sweep
    assert code == 0
    titles = {}
    for folder in (plan.reports_dir, droot / "reports" / "dynamic"):
        for name in ("summary.html", "index.html"):
            report = _check(browser, folder / name, tmp_path / f"{folder.name}-{name}.png")
            titles[folder.name, name] = report.title
            assert report.images >= (2 if name == "summary.html" else 1), (folder, name, report.images)
    # Every summary and index has its own tab title.
    assert len(set(titles.values())) == len(titles), titles


REAL = [REPOSITORY / "reports" / s / p for s in ("thesis", "dynamic") for p in ("summary.html", "index.html")]


@needs_chromium
@pytest.mark.parametrize("page", REAL, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_the_reproductions_pages_load_offline(browser, page):
    if not page.is_file():
        pytest.skip(f"{page.relative_to(REPOSITORY)} is made by `make reproduce` / `make reproduce-dynamic`")
    shot = page.parent / "machine" / "screenshots" / f"{page.stem}-1024.png"
    _check(browser, page, shot)


# --------------------------------------------------------------------------- the findings, without a browser



def _folders(tiny_sweep, tiny_dynamic_sweep):
    (_, plan, _), (droot, _, code, _) = tiny_sweep, tiny_dynamic_sweep
    assert code == 0
    return [("thesis", plan.reports_dir, answers.thesis_findings),
            ("dynamic", droot / "reports" / "dynamic", answers.dynamic_findings)]


def test_the_findings_box_comes_first_and_says_what_the_tables_say(tiny_sweep, tiny_dynamic_sweep):
    for study, folder, findings in _folders(tiny_sweep, tiny_dynamic_sweep):
        text = (folder / "summary.html").read_text(encoding="utf-8")
        body = text[text.index("<body"):]
        # Nothing but the title and a short paragraph before the box (no table, figure or output).
        before = body[: body.index('class="findings"')]
        assert "<table" not in before and "<img" not in before and "<pre" not in before, study
        assert len(re.sub(r"<[^>]+>", "", before).split()) < 120, study
        # The box holds the answer figure, small, and the page shows the same figure at full size.
        box = body[body.index('class="findings"'): body.index("</div>", body.index("</ul>", body.index('class="findings"')))]
        assert 'src="data:image/png;base64,' in box, study
        sentences = findings(folder / "tables")
        assert 3 <= len(sentences) <= 6, (study, sentences)
        for sentence in sentences:
            # Each sentence as the box renders it, with a link to a section of the page that exists.
            assert answers.markdown_inline(sentence) in box, (study, sentence)
            for anchor in re.findall(r"\]\(#([a-z0-9-]+)\)", sentence):
                assert f'id="{anchor}"' in text, (study, anchor)
        # The README's version (links to files) says the same words and numbers.
        strip = lambda t: re.sub(r"\]\([^)]*\)", "]", t)  # noqa: E731
        assert [strip(s) for s in sentences] == [strip(s) for s in findings(folder / "tables", page=False)]
        # What this does not show, and the one-line provenance, close the page.
        assert body.index("What this does not show") < body.index("Provenance: made ")


def _markdown_rows(path):
    lines = path.read_text(encoding="utf-8").splitlines()
    header = [h.strip() for h in lines[0].strip("|").split("|")]
    return [dict(zip(header, (c.strip() for c in line.strip("|").split("|")))) for line in lines[2:]]


def test_no_interval_the_sweeps_wrote_contradicts_its_verdict(tiny_sweep, tiny_dynamic_sweep):
    scanned = []
    for study, folder, _ in _folders(tiny_sweep, tiny_dynamic_sweep):
        for path in sorted((folder / "tables").glob("*.csv")):
            table = pd.read_csv(path)
            if not {"verdict", "ratio_low", "ratio_high"} <= set(table.columns):
                continue
            scanned.append(f"{study}/{path.stem}")
            assert set(table["verdict"]) <= set(verdicts.VERDICTS), path
            assert verdicts.contradictions(table).empty, (path, verdicts.contradictions(table))
            # The interval's level matches the verdict's test: it excludes 1 exactly when p Holm < alpha.
            tested = table[table["holm_p"].notna() & table["ci_level"].notna()]
            excludes = (tested["ratio_low"] > 1) | (tested["ratio_high"] < 1)
            assert (excludes == (tested["holm_p"] < verdicts.ALPHA)).all(), path
            # The Markdown beside it prints the same verdicts and intervals.
            rows = _markdown_rows(path.with_suffix(".md"))
            assert [r["verdict"] for r in rows] == list(table["verdict"]), path
            assert [r["ratio [CI]"] for r in rows] == [f"{r.ratio:.3f} [{r.ratio_low:.3f}, {r.ratio_high:.3f}]"
                                                      for r in table.itertuples()], path
    assert {"thesis/table1", "thesis/table1_by_miss_rate_layouts", "dynamic/when_it_helps"} <= set(scanned), scanned


def test_make_answers_fills_the_readme_from_the_tables_and_leaves_a_stale_study_alone(tiny_sweep, tiny_dynamic_sweep,
                                                                                      tmp_path):
    """``make answers`` on a copy of the repository's documents with the tiny sweeps' tables as the
    committed ones: every section is filled, every interval the README prints is a row of a table;
    a study whose tables predate the verdict rule keeps its sections and is named."""
    repository = answers.REPOSITORY
    for document in answers.documents():
        (tmp_path / document).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(repository / document, tmp_path / document)
    for study, folder, _ in _folders(tiny_sweep, tiny_dynamic_sweep):
        shutil.copytree(folder / "tables", tmp_path / "reports" / study / "tables")
    said = []
    assert answers.main(root=tmp_path, log=said.append) == 0
    for document in answers.documents():
        text = (tmp_path / document).read_text(encoding="utf-8")
        assert answers.document_text(document, text, root=tmp_path) == text  # current
        for name in ("thesis-answer", "dynamic-answer"):
            begin, end = answers.markers(name)
            assert text.split(begin)[1].split(end)[0].strip(), (document, name)  # filled
    readme = (tmp_path / "README.md").read_text(encoding="utf-8")
    rows = set()
    for path in (tmp_path / "reports").glob("*/tables/*.csv"):
        table = pd.read_csv(path)
        if {"ratio", "ratio_low", "ratio_high"} <= set(table.columns):
            rows |= {(f"{r.ratio:.3f}", f"{r.ratio_low:.3f}", f"{r.ratio_high:.3f}") for r in table.itertuples()}
    printed = re.findall(r"(\d\.\d{3}) \[(\d\.\d{3}), (\d\.\d{3})\]", readme)
    assert printed and set(printed) <= rows
    # The dynamic tables made before the rule (which had a verdict column, but no p_verdict, nor the
    # rule's interval): its sections stay, the thesis's are remade, and it says so.
    helps = tmp_path / "reports" / "dynamic" / "tables" / "when_it_helps.csv"
    old = pd.read_csv(helps).drop(columns=["p_verdict", "ratio", "ratio_low", "ratio_high", "ci_level"])
    old.assign(verdict=old["verdict"].replace({"equivalent": "no difference", "inconclusive": "no difference"})).to_csv(
        helps, index=False)
    begin, end = answers.markers("dynamic-answer")
    before = readme.split(begin)[1].split(end)[0]
    said.clear()
    assert answers.main(root=tmp_path, log=said.append) == 0
    assert (tmp_path / "README.md").read_text(encoding="utf-8").split(begin)[1].split(end)[0] == before
    assert any("dynamic study's tables predate the verdict rule" in s and "make reproduce-dynamic" in s for s in said)

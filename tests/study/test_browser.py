"""The summary and index pages in a real browser: headless Chromium (the distribution's package;
``.ci/run`` installs it where missing) loads each page from disk with the network off; every image
must decode, no console error be logged and no request leave for the network; a screenshot of the
first screen at 1,024 px is saved.

The pages are those of the tiny thesis and dynamic sweeps (``conftest``), and, where a reproduction
has made them, the real ones under ``reports/`` (their screenshots go to
``reports/<set>/machine/screenshots/``, which git ignores).  Without a Chromium the tests skip and
say why.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from browser import Browser, find_chromium

REPOSITORY = Path(__file__).resolve().parents[2]
CHROMIUM = find_chromium()
pytestmark = pytest.mark.skipif(
    CHROMIUM is None, reason="no Chromium on the PATH (chromium, chromium-browser or google-chrome; set $CHROMIUM): "
                             "install the distribution's package, e.g. `apt-get install chromium`, as .ci/run does")


@pytest.fixture(scope="module")
def browser():
    with Browser(CHROMIUM) as b:
        yield b


def _check(browser, page: Path, shot: Path):
    report = browser.load(page, screenshot=shot, width=1024, height=768)
    assert report.console_errors == [], (page, report.console_errors)
    assert report.external_requests == [], (page, report.external_requests)
    assert report.broken_images == [], (page, report.broken_images)
    assert shot.stat().st_size > 10_000  # a first screen with something on it
    return report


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


@pytest.mark.parametrize("page", REAL, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_the_reproductions_pages_load_offline(browser, page):
    if not page.is_file():
        pytest.skip(f"{page.relative_to(REPOSITORY)} is made by `make reproduce` / `make reproduce-dynamic`")
    shot = page.parent / "machine" / "screenshots" / f"{page.stem}-1024.png"
    _check(browser, page, shot)

"""HTML pages: offline (nothing from the network, every image inline), a reader's page without code
beside the page with code, linked both ways, and a run set's index that links every page.

The page tests render a small notebook whose outputs are built here (a PNG, a table, a markdown
image from a file); the end-to-end test runs a tiny sweep with its reports and checks every page
it writes.
"""

from __future__ import annotations

import base64
import html
import json
import os
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote, urlparse

import nbformat
import pytest

from fastslam_lite.study import pages

KERNELSPEC = {"name": "python3", "display_name": "Python 3", "language": "python"}
# A 1x1 PNG.
PNG = base64.b64encode(bytes.fromhex(
    "89504e470d0a1a0a0000000d4948445200000001000000010806000000"
    "1f15c4890000000d49444154789c6360f8cf00000301010018dd8db00000000049454e44ae426082")).decode()


class _Page(HTMLParser):
    """Every external resource, image source, link and code input of a page."""

    def __init__(self):
        super().__init__()
        self.scripts, self.stylesheets, self.images, self.links, self.styles = [], [], [], [], []
        self.inputs = 0
        self._in_style = False

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "script" and a.get("src") is not None:
            self.scripts.append(a["src"])
        if tag == "link" and "stylesheet" in (a.get("rel") or ""):
            self.stylesheets.append(a.get("href"))
        if tag in ("img", "source", "iframe", "embed"):
            self.images.append(a.get("src") or a.get("srcset") or "")
        if tag == "a" and a.get("href"):
            self.links.append(a["href"])
        if tag == "div" and "jp-InputArea-editor" in (a.get("class") or "").split():
            self.inputs += 1
        self._in_style = tag == "style"

    def handle_endtag(self, tag):
        self._in_style = False

    def handle_data(self, data):
        if self._in_style:
            self.styles.append(data)


def parse(path) -> _Page:
    page = _Page()
    page.feed(Path(path).read_text(encoding="utf-8"))
    return page


def offline_problems(path) -> list:
    """What a page would fetch from elsewhere: scripts and stylesheets with a source, images that
    are not data URIs, and CSS ``@import`` or ``url()`` of another file."""
    page = parse(path)
    problems = [f"script {s}" for s in page.scripts] + [f"stylesheet {s}" for s in page.stylesheets]
    problems += [f"image {s[:60]}" for s in page.images if not s.startswith("data:")]
    for css in page.styles:
        if "@import" in css:
            problems.append("CSS @import")
        for part in css.split("url(")[1:]:
            target = part.split(")", 1)[0].strip("'\" ")
            if not target.startswith(("data:", "#")):
                problems.append(f"CSS url({target[:60]})")
    return problems


def _notebook(folder: Path) -> Path:
    """An 'executed' notebook: parameters, injected parameters, a PNG, a table, a silent cell, a
    markdown image read from a file beside it."""
    (folder / "dot.png").write_bytes(base64.b64decode(PNG))
    nb = nbformat.v4.new_notebook(metadata={"kernelspec": KERNELSPEC})
    png = nbformat.v4.new_output("display_data", data={"image/png": PNG, "text/plain": "<Figure>"})
    table = nbformat.v4.new_output("execute_result", data={"text/html": "<table><tr><td>42.5</td></tr></table>",
                                                           "text/plain": "42.5"}, execution_count=4)
    nb.cells = [
        nbformat.v4.new_markdown_cell("# A page\n\nThe narrative. ![a dot](dot.png)"),
        nbformat.v4.new_code_cell("secret_default = 1  # a default", metadata={"tags": ["parameters"]}),
        nbformat.v4.new_code_cell('# Parameters\nsecret_default = 2\n', metadata={"tags": ["injected-parameters"]}),
        nbformat.v4.new_code_cell("import_only = True", execution_count=2),
        nbformat.v4.new_code_cell("draw_the_figure()", execution_count=3, outputs=[png]),
        nbformat.v4.new_code_cell("show_the_table()", execution_count=4, outputs=[table]),
    ]
    path = folder / "page.ipynb"
    nbformat.write(nb, path)
    return path


def test_reader_and_code_pages_are_offline_and_linked(tmp_path):
    nb = _notebook(tmp_path)
    index = tmp_path / "index.html"
    written = pages.render_html([nb], index=index)
    reader, code = tmp_path / "page.html", tmp_path / "page-code.html"
    assert written == [reader, code]
    for path in (reader, code):
        assert offline_problems(path) == [], path.name
        page = parse(path)
        # The output PNG and the markdown's image, both inline.
        assert len(page.images) == 2 and all(s.startswith("data:image/png;base64,") for s in page.images)
        assert os.path.relpath(index, tmp_path) in page.links
    text = reader.read_text()
    assert parse(reader).inputs == 0 and "draw_the_figure" not in text and "secret_default" not in text
    assert "42.5" in text and "The narrative." in text
    assert "page-code.html" in parse(reader).links and "page.html" in parse(code).links
    code_text = code.read_text()
    assert parse(code).inputs >= 4 and "draw_the_figure" in code_text and "secret_default" in code_text
    # Current pages are not rendered again; a newer notebook is.
    assert pages.render_html([nb], index=index) == []
    os.utime(nb, (reader.stat().st_mtime + 10,) * 2)
    assert pages.render_html([nb], index=index) == [reader, code]


def test_the_offline_check_catches_nbconverts_stock_page(tmp_path):
    """The check can fail: nbconvert's own lab page loads require.js and MathJax from a CDN."""
    from nbconvert import HTMLExporter

    body, _ = HTMLExporter().from_filename(str(_notebook(tmp_path)))
    (tmp_path / "stock.html").write_text(body)
    problems = offline_problems(tmp_path / "stock.html")
    assert any("require" in p for p in problems) and any("mathjax" in p.lower() for p in problems)
    (tmp_path / "img.html").write_text('<img src="https://example.org/a.png"><style>@import "x.css";</style>')
    assert len(offline_problems(tmp_path / "img.html")) == 2


# --------------------------------------------------------------------------- a sweep's pages


from conftest import NAME  # noqa: E402  (the shared tiny run set, swept once)


@pytest.fixture(scope="module")
def swept(tiny_sweep):
    return tiny_sweep


@pytest.mark.slow
def test_every_page_of_a_sweep_is_offline_with_its_images_inline(swept):
    root, plan, _ = swept
    htmls = sorted((root / "reports" / NAME).rglob("*.html"))
    expected = {f"{stem}{suffix}.html" for stem in ("summary", "environments", "e1-l25-p0.5", "e2-l25-p0.5")
                for suffix in ("", "-code")} | {"index.html"}
    assert {p.name for p in htmls} == expected
    for path in htmls:
        assert offline_problems(path) == [], path
    # The forest plot (small in the findings box and at full size) and figure 4 are on the summary
    # page, inline.
    assert sum(s.startswith("data:image/png;base64,") for s in parse(plan.reports_dir / "summary.html").images) == 3


@pytest.mark.slow
def test_reader_pages_first_code_pages_beside_them(swept):
    root, plan, _ = swept
    rep = plan.reports_dir
    for stem in ("summary", "environments", "runs/e1-l25-p0.5"):
        reader, code = rep / f"{stem}.html", rep / f"{stem}-code.html"
        assert parse(reader).inputs == 0 and parse(code).inputs > 0, stem
        assert Path(stem).name + "-code.html" in parse(reader).links
        assert Path(stem).name + ".html" in parse(code).links
        assert os.path.relpath(rep / "index.html", reader.parent) in parse(reader).links
    # The summary opens with its findings and the answer figure, then the evidence, what it does not
    # show, and the provenance line last; no list of written files on the reader's page.
    text = (rep / "summary.html").read_text()
    assert (text.index('class="findings"') < text.index('id="forest"') < text.index("Figure 4")
            < text.index("Table 1") < text.index("What this does not show") < text.index('<h2 id="Provenance"'))
    assert text.rindex("<h2") == text.index('<h2 id="Provenance"')
    assert "Provenance: made " in text and "numba " in text
    assert "tables/table1.csv" not in text and "tables/table1.csv" in (rep / "summary-code.html").read_text()
    # Distinct tab titles: the study's heading, with the set's name.
    assert f"<title>The thesis study: does pruning unseen landmarks make FastSLAM worse? · {NAME}</title>" in text


@pytest.mark.slow
def test_no_page_shows_a_temporary_or_absolute_path(swept):
    root, plan, _ = swept
    for path in plan.reports_dir.rglob("*.html"):
        text = path.read_text()
        assert "/fastslam-lite-" not in text, path  # a worker's temporary folder
        assert str(root) not in text, path
    for path in plan.reports_dir.rglob("*.ipynb"):  # (papermill's metadata keeps its own paths)
        cells = json.dumps(nbformat.read(path, as_version=4).cells)
        assert "/fastslam-lite-" not in cells and str(root) not in cells, path
    # The configuration notebook names the run file where the sweep stored it.
    nb = nbformat.read(plan.executed(plan.configurations[0]), as_version=4)
    injected = next(c for c in nb.cells if "injected-parameters" in c.metadata.get("tags", []))
    stored = f'out = "data/runs/{plan.name}/{plan.configurations[0].config_id}.parquet"  # as stored by the sweep'
    assert stored in injected.source
    # The report notebooks get folders relative to the root, where their kernel runs.
    nb = nbformat.read(plan.reports_dir / "summary.ipynb", as_version=4)
    injected = next(c for c in nb.cells if "injected-parameters" in c.metadata.get("tags", []))
    assert 'data_dir = "data/runs"' in injected.source and 'reports_dir = "reports"' in injected.source


@pytest.mark.slow
def test_the_index_links_every_page_figure_and_table(swept):
    root, plan, summary = swept
    index = plan.reports_dir / "index.html"
    assert summary.index == index and offline_problems(index) == []
    targets = {(index.parent / unquote(urlparse(h).path)).resolve() for h in parse(index).links}
    assert all(t.is_file() for t in targets), [t for t in targets if not t.is_file()]
    files = {p.resolve() for p in plan.reports_dir.rglob("*") if p.is_file() and not p.name.startswith(".")}
    assert files - targets == {index.resolve()}  # every file of the reports but the index itself
    text = index.read_text()
    assert "Start here" in text and "summary.html" in text
    # A table of contents: the abstract, the answer figure's thumbnail, a grid of the configurations.
    assert html.escape(plan.study.abstract[:40]) in text and 'href="figures/forest.png"' in text
    assert parse(index).images and all(s.startswith("data:image/png;base64,") for s in parse(index).images)
    assert "<th>environment</th><th>landmarks</th><th>miss rate 0.5</th>" in text
    assert "{" not in text.split("<h2>Settings and grid</h2>")[1]  # settings in words, not Python values
    assert json.loads((plan.data_dir / "sweep.json").read_text())["name"] == NAME


def test_pages_rendered_in_the_background_are_the_same_and_failures_surface(tmp_path):
    """The sweep renders the configurations' pages in a process of its own while its report
    notebooks run: the same pages as in this process; a notebook that cannot be read fails the
    wait with its name; leaving the block early stops the process."""
    from fastslam_lite.study.sweep import _background_pages

    here, there = tmp_path / "1" / "set", tmp_path / "2" / "set"  # the title names the set's folder
    here.mkdir(parents=True), there.mkdir(parents=True)
    pages.render_html([_notebook(here)], index=here / "index.html")
    nb = there / "page.ipynb"
    for name in ("page.ipynb", "dot.png"):
        (there / name).write_bytes((here / name).read_bytes())
    with _background_pages([nb], there / "index.html") as wait:
        wait()
    for name in ("page.html", "page-code.html"):
        assert (there / name).read_text() == (here / name).read_text()
    broken = tmp_path / "broken.ipynb"
    broken.write_text("{ not json")
    with pytest.raises(RuntimeError, match="broken.ipynb|JSON|Notebook"):
        with _background_pages([broken], tmp_path / "index.html") as wait:
            wait()
    with pytest.raises(KeyboardInterrupt):
        with _background_pages([nb], there / "index.html"):
            raise KeyboardInterrupt
    assert not list(tmp_path.rglob(".*tmp*"))

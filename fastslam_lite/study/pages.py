"""HTML pages: executed notebooks as offline reader and code pages, and a run set's index.

* :func:`render_html` - each executed notebook ``X.ipynb`` as two pages beside it: ``X.html``, the
  reader's page (the narrative, figures, tables and printed results, no code) and ``X-code.html``
  (every cell with its code); each links to the other, and to the run set's index, at its top;
* :func:`reader_page`, :func:`code_page` - the two pages' paths for a notebook;
* :func:`write_index` - ``reports/NAME/index.html``, linking every page, figure and table of a run
  set.

Every page works offline: nothing is loaded from the network.  nbconvert's lab template loads
require.js, MathJax, mermaid and the widget manager from CDNs; :data:`TEMPLATE` leaves them out,
since no notebook of the study needs them (no widgets, no mermaid, no LaTeX in the markdown: a
``$...$`` formula would show as its TeX source).  The lab template inlines its stylesheets, output
images are data URIs, and images that the markdown references are embedded (``embed_images``).
"""

from __future__ import annotations

import html
import os
from pathlib import Path

from fastslam_lite.files import atomic_write_text

#: Suffix of a notebook's code page: ``summary.ipynb`` -> ``summary-code.html``.
CODE_SUFFIX = "-code"
#: Cells a reader never needs to see: the notebook's defaults and papermill's injected values.
PARAMETER_TAGS = ("parameters", "injected-parameters")

#: nbconvert's lab template without the scripts it loads from CDNs, and with the page's links
#: (``resources['page_links']``, HTML) at the top of the body.
TEMPLATE = """\
{%- extends 'lab/index.html.j2' -%}
{%- block html_head_js -%}{%- endblock html_head_js -%}
{%- block jupyter_widgets -%}{%- endblock jupyter_widgets -%}
{%- block html_head_js_mathjax -%}{%- endblock html_head_js_mathjax -%}
{%- block html_head_js_mermaidjs -%}{%- endblock html_head_js_mermaidjs -%}
{%- block body_header -%}
{{ super() }}
{%- if resources.page_links %}
<nav class="page-links" style="font-size: 0.85em; padding: 0.4em 1em; margin-bottom: 0.5em;
     border-bottom: 1px solid #ddd;">{{ resources.page_links }}</nav>
{%- endif %}
{%- endblock body_header -%}
"""

_STYLE = """body { font-family: system-ui, sans-serif; max-width: 60em; margin: 2em auto; padding: 0 1em;
       line-height: 1.45; color: #222; }
table { border-collapse: collapse; margin: 0.5em 0 1.5em; }
th, td { border-bottom: 1px solid #ddd; padding: 0.25em 0.8em; text-align: left; vertical-align: top; }
code { font-size: 0.95em; }"""


def reader_page(notebook) -> Path:
    """``X.ipynb`` -> ``X.html``, the page without code."""
    return Path(notebook).with_suffix(".html")


def code_page(notebook) -> Path:
    """``X.ipynb`` -> ``X-code.html``, the page with every code cell."""
    notebook = Path(notebook)
    return notebook.with_name(f"{notebook.stem}{CODE_SUFFIX}.html")


def _exporter(reader: bool):
    import jinja2
    from nbconvert import HTMLExporter

    return HTMLExporter(extra_loaders=[jinja2.DictLoader({"fastslam_lite.html.j2": TEMPLATE})],
                        template_file="fastslam_lite.html.j2", embed_images=True, exclude_input=reader,
                        exclude_input_prompt=reader, exclude_output_prompt=reader)


def _reader_cells(nb):
    """The cells of the reader's page: markdown, and the code cells that show something (their
    outputs; the parameter cells and code that prints nothing leave no empty box behind)."""
    cells = []
    for cell in nb.cells:
        tags = cell.get("metadata", {}).get("tags", [])
        if cell.cell_type == "code" and (not cell.get("outputs") or any(t in tags for t in PARAMETER_TAGS)):
            continue
        cells.append(cell)
    return cells


def _link(href: Path, here: Path, text: str) -> str:
    rel = os.path.relpath(href, here.parent)
    return f'<a href="{html.escape(Path(rel).as_posix(), quote=True)}">{html.escape(text)}</a>'


def _links(page: Path, other: Path, other_text: str, index) -> str:
    parts = [_link(other, page, other_text)]
    if index is not None:
        parts.append(_link(Path(index), page, "every page of this run set"))
    return " &middot; ".join(parts)


def render_html(notebooks, index=None) -> list:
    """Render executed notebooks to their reader and code pages beside them, skipping current ones.

    Parameters
    ----------
    notebooks : iterable of path
        Executed notebooks (``.ipynb``).
    index : path, optional
        The run set's index page, linked from the top of every page.

    Returns
    -------
    list of Path
        The pages written (a notebook whose two pages are newer than it is skipped).
    """
    import nbformat

    exporters = {}
    written = []
    for nb_path in notebooks:
        nb_path = Path(nb_path)
        reader, code = reader_page(nb_path), code_page(nb_path)
        mtime = nb_path.stat().st_mtime
        if all(p.exists() and p.stat().st_mtime >= mtime for p in (reader, code)):
            continue
        nb = nbformat.read(nb_path, as_version=4)
        for page, other, other_text, is_reader in (
                (reader, code, "the same page with its code", True),
                (code, reader, "the reader's page (without code)", False)):
            shown = nbformat.from_dict(nb)
            if is_reader:
                shown.cells = _reader_cells(nb)
            if is_reader not in exporters:
                exporters[is_reader] = _exporter(is_reader)
            body, _ = exporters[is_reader].from_notebook_node(shown, resources={
                "metadata": {"name": nb_path.stem, "path": str(nb_path.parent)},
                "page_links": _links(page, other, other_text, index)})
            atomic_write_text(page, body)
            written.append(page)
    return written


# --------------------------------------------------------------------------- the index


def _row(cells) -> str:
    return "<tr>" + "".join(f"<td>{c}</td>" for c in cells) + "</tr>"


def _table(header, rows) -> str:
    if not rows:
        return "<p>none</p>"
    head = "<tr>" + "".join(f"<th>{html.escape(h)}</th>" for h in header) + "</tr>"
    return f"<table>{head}{''.join(_row(r) for r in rows)}</table>"


def _files_by_stem(folder: Path, here: Path) -> list:
    """One row per file stem of ``folder``: the stem and a link to each of its formats."""
    stems = {}
    for p in sorted(folder.glob("*")) if folder.is_dir() else ():
        if p.is_file() and not p.name.startswith("."):
            stems.setdefault(p.stem, []).append(p)
    return [[html.escape(stem), " &middot; ".join(_link(p, here, p.suffix.lstrip(".").upper()) for p in paths)]
            for stem, paths in stems.items()]


def write_index(plan) -> Path:
    """Write ``reports/NAME/index.html``: every page, figure and table of the run set ``plan``.

    Lists what exists: the study's report pages in their order (reader and code pages and the
    executed notebook), each configuration's pages in grid order, the figures and the tables (each
    file stem with its formats), and the set's settings and grid.  Links are relative, so the
    folder can be moved or served as it is.
    """
    index = plan.reports_dir / "index.html"

    def pages(notebook: Path, label: str) -> list:
        return [label] + [_link(p, index, text) if p.is_file() else "" for p, text in
                          ((reader_page(notebook), "page"), (code_page(notebook), "with code"),
                           (notebook, "notebook"))]

    reports = [pages(plan.reports_dir / f"{s.page}.ipynb",
                     html.escape(s.page if s.page == s.name else f"{s.page} ({s.name})"))
               for s in plan.study.reports if (plan.reports_dir / f"{s.page}.ipynb").is_file()]
    configurations = [pages(plan.executed(c), html.escape(c.config_id)) for c in plan.configurations
                      if plan.executed(c).is_file()]
    settings = [[html.escape(k), f"<code>{html.escape(repr(v))}</code>"]
                for k, v in {**plan.settings, **plan.grid}.items()]
    front = next((s for s in plan.study.reports if s.name == plan.study.front_page), None)
    start = ""
    if front is not None and reader_page(plan.reports_dir / f"{front.page}.ipynb").is_file():
        start = (f"<p>Start here: {_link(reader_page(plan.reports_dir / f'{front.page}.ipynb'), index, front.page)}"
                 " (results without code; every page links to its version with the code).</p>")
    body = "\n".join([
        f"<h1>Run set {html.escape(plan.name)}</h1>",
        f"<p>Study <code>{html.escape(plan.study.name)}</code>, {len(plan.configurations)} configurations.</p>",
        start,
        "<h2>Reports</h2>", _table(["report", "page", "with code", "notebook"], reports),
        "<h2>Configurations</h2>", _table(["configuration", "page", "with code", "notebook"], configurations),
        "<h2>Figures</h2>", _table(["figure", "files"], _files_by_stem(plan.reports_dir / "figures", index)),
        "<h2>Tables</h2>", _table(["table", "files"], _files_by_stem(plan.reports_dir / "tables", index)),
        "<h2>Settings and grid</h2>", _table(["parameter", "value"], settings),
    ])
    atomic_write_text(index, "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
                             f"<title>Run set {html.escape(plan.name)}</title>\n<style>\n{_STYLE}\n</style>\n"
                             f"</head>\n<body>\n{body}\n</body>\n</html>\n")
    return index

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

from fastslam_lite.analysis.tables import setting_text
from fastslam_lite.files import atomic_write_text
from fastslam_lite.study.spec import value_text

#: Suffix of a notebook's code page: ``summary.ipynb`` -> ``summary-code.html``.
CODE_SUFFIX = "-code"
#: Cells a reader never needs to see: the notebook's defaults and papermill's injected values.
PARAMETER_TAGS = ("parameters", "injected-parameters")
#: Cells shown on the code page only (lists of the files a notebook wrote).
CODE_ONLY_TAG = "code-page-only"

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
        if cell.cell_type == "code" and (not cell.get("outputs") or any(t in tags for t in PARAMETER_TAGS)
                                         or CODE_ONLY_TAG in tags):
            continue
        cells.append(cell)
    return cells


def _link(href: Path, here: Path, text: str) -> str:
    rel = os.path.relpath(href, here.parent)
    return f'<a href="{html.escape(Path(rel).as_posix(), quote=True)}">{html.escape(text)}</a>'


def page_title(nb, fallback: str) -> str:
    """A page's tab title: the notebook's first ``# `` heading (so that two studies' summaries differ)."""
    for cell in nb.cells:
        if cell.cell_type == "markdown":
            for line in cell.source.splitlines():
                if line.startswith("# "):
                    return line[2:].strip()
    return fallback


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
        title = page_title(nb, nb_path.stem)
        if nb_path.parent.name == "runs":  # a configuration's page: its id first, so that tabs differ
            title = f"{nb_path.stem}: {title}"
        if index is not None:
            title += f" · {Path(index).parent.name}"
        for page, other, other_text, is_reader in (
                (reader, code, "the same page with its code", True),
                (code, reader, "the reader's page (without code)", False)):
            shown = nbformat.from_dict(nb)
            if is_reader:
                shown.cells = _reader_cells(nb)
            if is_reader not in exporters:
                exporters[is_reader] = _exporter(is_reader)
            body, _ = exporters[is_reader].from_notebook_node(shown, resources={
                "metadata": {"name": title if is_reader else f"{title} (with code)", "path": str(nb_path.parent)},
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


def _configuration_grid(plan, index: Path) -> str:
    """The configurations as a table of contents: one row per value of every axis but the last (a
    layout), one column per value of the last axis (miss rate or scenario), each cell the links to
    the page, its code page and the executed notebook."""
    axes = plan.study.axes
    if not axes:
        return "<p>none</p>"
    last = axes[-1]
    columns = list(dict.fromkeys(c.parameters[last.parameter] for c in plan.configurations))
    rows = {}
    for c in plan.configurations:
        key = tuple(c.parameters[a.parameter] for a in axes[:-1])
        rows.setdefault(key, {})[c.parameters[last.parameter]] = c
    head = "".join(f"<th>{html.escape(a.parameter.replace('_', ' '))}</th>" for a in axes[:-1])
    head += "".join(f"<th>{html.escape(last.parameter.replace('_', ' '))} {html.escape(value_text(v))}</th>"
                    for v in columns)
    body = []
    for key, cells in rows.items():
        tds = "".join(f"<td>{html.escape(value_text(v))}</td>" for v in key)
        for v in columns:
            c = cells.get(v)
            nb = plan.executed(c) if c is not None else None
            if nb is not None and reader_page(nb).is_file():
                links = [_link(reader_page(nb), index, "page")]
                if code_page(nb).is_file():
                    links.append(_link(code_page(nb), index, "code"))
                links.append(_link(nb, index, "notebook"))
                tds += f"<td>{' · '.join(links)}</td>"
            else:
                tds += "<td>not run</td>"
        body.append(f"<tr>{tds}</tr>")
    return f'<table class="grid"><tr>{head}</tr>{"".join(body)}</table>'


def scaled_png(png: Path, scale=0.5) -> bytes:
    """The PNG file ``png`` reduced by the whole factor k = round(1 / ``scale``), as PNG bytes: each
    output pixel the mean of a k x k block (an antialiased reduction; the last partial rows and
    columns are dropped)."""
    import io

    from matplotlib import image

    pixels = image.imread(png)  # (H, W, channels), floats in [0, 1]
    k = max(1, round(1 / scale))
    h, w = pixels.shape[0] // k * k, pixels.shape[1] // k * k
    small = pixels[:h, :w].reshape(h // k, k, w // k, k, -1).mean(axis=(1, 3))
    buffer = io.BytesIO()
    image.imsave(buffer, small.squeeze(), format="png")
    return buffer.getvalue()


def _thumbnail(png: Path, scale=0.45) -> str:
    """A PNG as a ``data:`` URI, scaled by ``scale`` (inline like every image of the pages, so that the
    index works offline on its own, and small)."""
    import base64

    return "data:image/png;base64," + base64.b64encode(scaled_png(png, scale)).decode("ascii")


def _other_studies(plan, index: Path) -> list:
    """The indexes of the other run sets beside this one (``reports/*/index.html``)."""
    return [_link(p, index, p.parent.name) for p in sorted(plan.reports_dir.parent.glob("*/index.html"))
            if p.parent != plan.reports_dir]


def write_index(plan) -> Path:
    """Write ``reports/NAME/index.html``, the run set's table of contents.

    From the top: the study's title and three-line abstract, the answer figure's thumbnail linking
    to the summary page, one line per report page (reader's page, with code, notebook), the
    configurations as a grid (environment x density by miss rate or scenario), the figures and
    tables (each file stem with its formats; machine-dependent results apart), the other run sets
    beside this one, and the set's settings and grid in words.  Links are relative, so the folder can
    be moved or served as it is.
    """
    index = plan.reports_dir / "index.html"
    study = plan.study

    def pages(notebook: Path, label: str) -> list:
        return [label] + [_link(p, index, text) if p.is_file() else "" for p, text in
                          ((reader_page(notebook), "page"), (code_page(notebook), "with code"),
                           (notebook, "notebook"))]

    reports = [pages(plan.reports_dir / f"{s.page}.ipynb",
                     html.escape(s.page if s.page == s.name else f"{s.page} ({s.name})"))
               for s in study.reports if (plan.reports_dir / f"{s.page}.ipynb").is_file()]
    settings = [[html.escape(k.replace("_", " ")), html.escape(setting_text(v))]
                for k, v in {**plan.settings, **plan.grid}.items()]
    front = next((s for s in study.reports if s.name == study.front_page), None)
    start, thumb = "", ""
    summary = reader_page(plan.reports_dir / f"{front.page}.ipynb") if front is not None else None
    if summary is not None and summary.is_file():
        start = (f"<p><strong>Start here: {_link(summary, index, 'the answer (' + front.page + ')')}</strong> — the "
                 "findings, the figure that answers, the evidence and what it does not show; every page links to "
                 "its version with the code.</p>")
        figure = plan.reports_dir / "figures" / (study.answer_figure or "")
        if study.answer_figure and figure.is_file():
            href = html.escape(Path(os.path.relpath(summary, index.parent)).as_posix(), quote=True)
            thumb = (f'<p><a href="{href}"><img src="{_thumbnail(figure)}" alt="the answer figure: '
                     f'{html.escape(study.answer_figure)}" style="max-width: 28em; width: 100%; '
                     f'border: 1px solid #ccc;"></a><br>{_link(figure, index, "the figure at full size")}</p>')
    others = _other_studies(plan, index)
    machine = plan.reports_dir / "machine"
    body = "\n".join([
        f"<h1>{html.escape(study.title or f'Run set {plan.name}')}</h1>",
        f"<p>{html.escape(study.abstract)} Run set <code>{html.escape(plan.name)}</code>, "
        f"{len(plan.configurations)} configurations.</p>" if study.abstract else
        f"<p>Study <code>{html.escape(study.name)}</code>, run set <code>{html.escape(plan.name)}</code>, "
        f"{len(plan.configurations)} configurations.</p>",
        start, thumb,
        "<h2>Pages</h2>", _table(["report", "page", "with code", "notebook"], reports),
        "<h2>Configurations</h2>", _configuration_grid(plan, index),
        "<h2>Figures</h2>", _table(["figure", "files"], _files_by_stem(plan.reports_dir / "figures", index)),
        "<h2>Tables</h2>", _table(["table", "files"], _files_by_stem(plan.reports_dir / "tables", index)),
        *(["<h2>Machine-dependent results (not committed)</h2>",
           _table(["table", "files"], _files_by_stem(machine, index))] if machine.is_dir() else []),
        "<h2>Other run sets</h2>", f"<p>{' · '.join(others)}</p>" if others else "<p>none beside this one</p>",
        "<h2>Settings and grid</h2>", _table(["parameter", "value"], settings),
    ])
    title = f"{study.title or 'Run set ' + plan.name} · {plan.name} (index)"
    atomic_write_text(index, "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
                             f"<title>{html.escape(title)}</title>\n<style>\n{_STYLE}\n</style>\n"
                             f"</head>\n<body>\n{body}\n</body>\n</html>\n")
    return index

"""Each study's answer in sentences, made from its committed tables: one source for the summary
pages' findings boxes and the README's answer sections.

* :func:`thesis_findings`, :func:`dynamic_findings` - three to six sentences with their numbers,
  each ending in a link to its evidence, from the CSV tables a study's aggregate notebook writes
  (``reports/<set>/tables/``).  The notebook calls them on the tables it has just written (links to
  the page's sections); ``make answers`` (``python -m fastslam_lite.study.answers``) on the committed
  tables (links to the files) to rewrite the README's sections between their markers, and
  ``tests/study/test_answers.py`` fails while the README differs from what the tables make.
* :func:`findings_html` - a findings box for a page; :func:`limitations` - "What this does not show".

The sentences name no method or scenario the tables do not hold: a new variant's rows flow in.
"""

from __future__ import annotations

import base64
import html
import re
from pathlib import Path

import numpy as np
import pandas as pd

from fastslam_lite.analysis.tables import format_p, format_share
from fastslam_lite.analysis.verdicts import MARGIN
from fastslam_lite.files import atomic_write_text
from fastslam_lite.study.spec import NOTEBOOKS

REPOSITORY = NOTEBOOKS.parent

#: Anchors of the evidence on the summary pages (``<a id="...">`` in the notebooks' markdown) and
#: the committed file that holds the same numbers (for the README), by key.
THESIS_EVIDENCE = {
    "table1": ("#table1", "reports/thesis/tables/table1.md"),
    "forest": ("#forest", "reports/thesis/figures/forest.png"),
    "by_rate": ("#by-miss-rate", "reports/thesis/tables/table1_by_miss_rate_layouts.md"),
    "claims": ("#claims", "reports/thesis/tables/thesis_vs_reproduction.md"),
    "one_seed": ("#one-seed", "reports/thesis/tables/one_seed_protocol.md"),
    "means": ("#means", "reports/thesis/tables/last_lap_error_means.md"),
}
DYNAMIC_EVIDENCE = {
    "answer": ("#answer", "reports/dynamic/figures/answer.png"),
    "verdicts": ("#verdicts", "reports/dynamic/tables/when_it_helps.md"),
    "references": ("#references", "reports/dynamic/tables/references.md"),
    "consistency": ("#consistency", "reports/dynamic/tables/consistency.md"),
    "miss_term": ("#miss-term", "reports/dynamic/tables/miss_term_hypotheses.md"),
    "fastslam2": ("#fastslam2", "reports/dynamic/tables/verdict_changes_fastslam2.md"),
}



def read_table(directory, name) -> pd.DataFrame:
    """``directory/name.csv`` (pandas reads every float back as written, so that a page and the README
    made from the same file say the same digits)."""
    return pd.read_csv(Path(directory) / f"{name}.csv")


def _link(text, key, evidence, page):
    href = evidence[key][0 if page else 1]
    return f"[{text}]({href})"


def _interval(row) -> str:
    return f"{row.ratio:.3f} [{row.ratio_low:.3f}, {row.ratio_high:.3f}]"


def _p(row) -> str:
    if not np.isfinite(row.p_verdict):
        return "identical in every layout"
    name = "equivalence p" if row.verdict == "equivalent" else "p Holm"
    return f"{name} {format_p(row.p_verdict)}"


def _change(ratio) -> str:
    """A ratio as a signed percentage: ``+2.8 %``, ``−11 %``."""
    pct = 100 * (ratio - 1)
    text = f"{abs(pct):.1f}" if abs(pct) < 10 else f"{abs(pct):.0f}"
    return ("+" if pct >= 0 else "−") + text + " %"


# --------------------------------------------------------------------------- the thesis study


def thesis_findings(tables_dir, page=True) -> list:
    """The thesis study's findings, one Markdown sentence each, from its tables (``table1``,
    ``table1_by_miss_rate_layouts``, ``one_seed_protocol``, ``last_lap_error_means``,
    ``first_difference_summary``); ``page``: links to the summary page's sections, else to the files."""
    ev = lambda text, key: _link(text, key, THESIS_EVIDENCE, page)  # noqa: E731
    t1 = read_table(tables_dir, "table1")
    layouts = t1[t1["pairing"].str.startswith("per layout")].set_index("method")
    by_rate = read_table(tables_dir, "table1_by_miss_rate_layouts")
    one = read_table(tables_dir, "one_seed_protocol")
    means = read_table(tables_dir, "last_lap_error_means")
    out = []
    parts = [f"`{m}` {_change(r.ratio)} ({r.verdict}: {_interval(r)}, {_p(r)})" for m, r in layouts.iterrows()]
    n = int(layouts["n"].iloc[0])
    out.append(f"Over the {n} layouts, the last-lap error of the pruning rules against `original`: "
               + "; ".join(parts) + f" ({ev('table 1', 'table1')}).")
    thesis = {"counter": "significantly worse (p = 0.002)", "ellipse": "not different (p = 0.422)"}
    said = [f"`{m}` {thesis[m]}: {'confirmed' if _agrees(m, r.verdict) else 'not confirmed'} (here {r.verdict}, "
            f"worse in {format_share(r.share_worse)} of layouts)" for m, r in layouts.iterrows() if m in thesis]
    if said:
        out.append("The thesis found " + "; ".join(said) + f" ({ev('the claims', 'claims')}).")
    rates = []
    for m, part in by_rate.groupby("method", sort=False):
        part = part.sort_values("miss_rate")
        rates.append(f"`{m}` " + ", ".join(f"{_change(r.ratio)} at p = {r.miss_rate:g} ({r.verdict})"
                                           for r in part.itertuples()))
    out.append("Per miss rate, against `original`: " + "; ".join(rates) + f" ({ev('forest plot', 'forest')}, "
               f"{ev('per miss rate', 'by_rate')}).")
    if {"original", "original-nomiss"} <= set(means.columns):
        cost = means["original"].mean() / means["original-nomiss"].mean()
        little = abs(cost - 1) < MARGIN  # within the practical margin: little to win back
        out.append(f"The misses themselves cost `original` {_change(cost)} error against the same filter without "
                   f"misses ({means['original'].mean():.3f} m against {means['original-nomiss'].mean():.3f} m)"
                   + (", so there is little for negative information to win back" if little else "")
                   + f" ({ev('mean errors', 'means')}).")
    wide = one.pivot_table(index="seed", columns="method", values="conclusion", aggfunc="first")
    if {"counter", "ellipse"} <= set(wide.columns):
        both = int(((wide["counter"] == "worse") & (wide["ellipse"] == "not significant")).sum())
        same = int((wide["ellipse"] == "not significant").sum())
        out.append(f"With one seed, as in the thesis, the t-test calls `ellipse` not different for {same} of "
                   f"{len(wide)} seeds and reproduces both of the thesis's conclusions for {both} "
                   f"({ev('one seed', 'one_seed')}).")
    return out


def _agrees(method, verdict) -> bool:
    return verdict == "hurts" if method == "counter" else verdict in ("equivalent", "inconclusive")


# --------------------------------------------------------------------------- the dynamic study


def _row_name(r) -> str:
    return f"`{r.method}` in {r.scenario} ({r.association})"


def dynamic_findings(tables_dir, page=True) -> list:
    """The dynamic study's findings, one Markdown sentence each, from ``when_it_helps`` and
    ``references``; ``page``: links to the summary page's sections, else to the files."""
    ev = lambda text, key: _link(text, key, DYNAMIC_EVIDENCE, page)  # noqa: E731
    helps = read_table(tables_dir, "when_it_helps")
    refs = read_table(tables_dir, "references").set_index("scenario")
    out = []
    gospa, pose = helps[helps["metric"] == "last_lap_gospa"], helps[helps["metric"] == "last_lap_error"]
    counts = gospa["verdict"].value_counts()
    best = gospa[gospa["verdict"] == "helps"].sort_values("ratio").head(3)
    gains = "; ".join(f"{_row_name(r)} {_interval(r)}" for r in best.itertuples())
    out.append(f"**Map.** Negative information improves the map (last-lap GOSPA) in {counts.get('helps', 0)} of "
               f"{len(gospa)} (scenario, association, method) rows and worsens it in {counts.get('hurts', 0)}"
               + (f"; the largest gains: {gains}" if gains else "")
               + f" ({ev('answer figure', 'answer')}, {ev('verdicts', 'verdicts')}).")
    moved = pose[pose["verdict"].isin(["helps", "hurts"])]
    listed = "; ".join(f"{_row_name(r)} {r.verdict} ({_interval(r)}, {_p(r)})" for r in moved.itertuples())
    pc = pose["verdict"].value_counts()
    out.append(f"**Pose.** The last-lap error changes in {len(moved)} of {len(pose)} rows"
               + (f": {listed}" if listed else "")
               + f"; {pc.get('equivalent', 0)} rows are equivalent within ±{100 * MARGIN:g} % and "
                 f"{pc.get('inconclusive', 0)} inconclusive ({ev('verdicts', 'verdicts')}).")
    if "change costs (original/known ÷ unchanged)" in refs.columns:
        cost = refs["change costs (original/known ÷ unchanged)"]
        worst = cost.idxmax()
        out.append(f"The costliest change is {worst}: `original` with known association ends with "
                   f"{refs.loc[worst, 'original/known']:.2f} m last-lap error against {refs.loc[worst, 'unchanged']:.2f} m "
                   f"in the unchanged world ({cost[worst]:.1f}×); localisation with the true map reaches "
                   f"{refs['true-map'].min():.2f}–{refs['true-map'].max():.2f} m and dead reckoning "
                   f"{refs['dead-reckoning'].mean():.2f} m ({ev('references', 'references')}).")
    decided = helps.groupby("scenario")["verdict"].apply(lambda v: not (v == "helps").any())
    idle = [s for s in dict.fromkeys(helps["scenario"]) if decided.get(s, False)]
    if idle:
        names = idle[0] if len(idle) == 1 else f"{', '.join(idle[:-1])} and {idle[-1]}"
        out.append(f"In {names} no method helps either the map or the pose with either association "
                   f"({ev('verdicts', 'verdicts')}).")
    cells = gospa.loc[gospa.groupby(["scenario", "association"])["ratio"].idxmin()]
    top = cells["method"].value_counts()
    if len(top):
        out.append(f"`{top.index[0]}` has the lowest GOSPA ratio in {int(top.iloc[0])} of {len(cells)} "
                   f"(scenario, association) cells ({ev('verdicts', 'verdicts')}).")
    hypotheses = Path(tables_dir) / "miss_term_hypotheses.csv"
    alone = helps[helps["method"] == "weigh"]
    if hypotheses.is_file() and len(alone):
        held = read_table(tables_dir, "miss_term_hypotheses")
        checks = read_table(tables_dir, "miss_term_checks")
        moved = alone[alone["verdict"].isin(["helps", "hurts"])]
        listed = "; ".join(f"{r.scenario} ({r.association}) {r.verdict} the "
                           f"{'pose' if r.metric == 'last_lap_error' else 'map'} ({_interval(r)})"
                           for r in moved.itertuples())
        h3 = checks[checks["hypothesis"] == "H3"]
        added = ", ".join(f"{'pose' if r.metric == 'last_lap_error' else 'GOSPA'} ratio {r.estimate:.3f} "
                          f"({r.verdict})" for r in h3.itertuples())
        out.append(f"**Weighing the particles by what they did not see.** The term alone (`weigh`) changes "
                   f"{len(moved)} of {len(alone)} rows" + (f": {listed}" if listed else "")
                   + (f"; added to the existence filter (`existence+weigh` against `existence`, clutter, unknown "
                      f"association) it gives {added}" if added else "") + ". The hypotheses: "
                   + ", ".join(f"{r.hypothesis} {r.held}" for r in held.itertuples())
                   + f" ({ev('hypotheses', 'miss_term')}).")
    return out


def fastslam2_finding(tables_dir, page=True) -> str:
    """The sentence on FastSLAM 2.0 (with tentative landmarks) beside FastSLAM 1.0: how many verdicts
    change and which, and what the better filter does with unknown association in clutter ("" for
    a set of FastSLAM 1.0 alone); ``page``: a link to the summary page's section, else to the file."""
    if not (Path(tables_dir) / "verdict_changes_fastslam2.csv").is_file():
        return ""
    ev = lambda text, key: _link(text, key, DYNAMIC_EVIDENCE, page)  # noqa: E731
    changes = read_table(tables_dir, "verdict_changes_fastslam2")
    changed = changes[changes["changed"].astype(bool)]
    shown = 4  # the front door has room for a few; the page and results.md list every row
    listed = "; ".join(f"{_row_name(r)} on the {'pose' if r.metric == 'last_lap_error' else 'map'}: "
                       f"{r.verdict_fastslam1} → {r.verdict_fastslam2}" for r in changed.head(shown).itertuples())
    if len(changed) > shown:
        listed += f"; and {len(changed) - shown} more"
    text = (f"**With FastSLAM 2.0 and tentative landmarks** {len(changed)} of {len(changes)} verdicts change"
            + (f" ({listed})" if listed else ""))
    filters = read_table(tables_dir, "filters")
    clutter = filters[filters["scenario"] == "clutter"].set_index("proposal")
    if {"fastslam1", "fastslam2"} <= set(clutter.index):
        text += (f"; in clutter with unknown association `original` ends the last lap "
                 f"{clutter.loc['fastslam1', 'original/unknown']:.2f} m off with FastSLAM 1.0 and "
                 f"{clutter.loc['fastslam2', 'original/unknown']:.2f} m with FastSLAM 2.0 (dead reckoning "
                 f"{clutter.loc['fastslam2', 'dead-reckoning']:.2f} m)")
    return text + f" ({ev('FastSLAM 2.0', 'fastslam2')})."


# --------------------------------------------------------------------------- pages


FINDINGS_STYLE = ("border: 2px solid #0072B2; border-radius: 6px; padding: 0.6em 1.2em; margin: 0.8em 0 1.2em; "
                  "background: #f3f8fc;")


def markdown_inline(text) -> str:
    """The little Markdown the findings use (``code``, **bold**, [links](href)) as HTML."""
    text = html.escape(text, quote=False)
    text = re.sub(r"`([^`]+)`", r"<code>\1</code>", text)
    text = re.sub(r"\*\*([^*]+)\*\*", r"<strong>\1</strong>", text)
    return re.sub(r"\[([^\]]+)\]\(([^)]+)\)", lambda m: f'<a href="{html.escape(m[2], quote=True)}">{m[1]}</a>', text)


def findings_html(sentences, title="Findings", rule=None, figure=None, figure_link="#answer") -> str:
    """The findings box of a summary page: the sentences as a list, beside them (``figure``, a PNG
    file) a small copy of the answer figure linking to it at full size (``figure_link``), so that the
    first screen holds the answer and its figure; under them the verdict rule where given."""
    items = "".join(f"<li>{markdown_inline(s)}</li>" for s in sentences)
    foot = f'<p style="font-size: 0.9em; margin-top: 0.6em;">{markdown_inline(rule)}</p>' if rule else ""
    thumb = ""
    if figure is not None:
        data = base64.b64encode(_scaled_png(Path(figure))).decode("ascii")
        thumb = (f'<a href="{html.escape(figure_link, quote=True)}" style="float: right; width: 36%; '
                 f'margin: 0 0 0.6em 1em;"><img src="data:image/png;base64,{data}" alt="the answer figure '
                 f'(full size below)" style="width: 100%; border: 1px solid #ccc;"></a>')
    return (f'<div class="findings" style="{FINDINGS_STYLE} overflow: auto;">{thumb}<h2 id="findings" '
            f'style="margin-top: 0.3em;">{html.escape(title)}</h2><ul>{items}</ul>{foot}</div>')


def _scaled_png(path, scale=0.5) -> bytes:
    """``path`` (a PNG) at ``scale`` of its size, as PNG bytes."""
    from fastslam_lite.study.pages import scaled_png

    return scaled_png(path, scale)


def limitations(study, numbers=None) -> str:
    """"What this does not show", as Markdown: the limits every reader should weigh, with numbers
    from the run set where they exist (``numbers``: names to values, e.g. ``nees_low``)."""
    n = numbers or {}
    common = [
        "**Simulation only.** Every run is Bailey & Nieto's simulator with its noise models; no real sensor, "
        "no model mismatch beyond what the simulator draws.",
        f"**{n.get('layouts', 18)} layouts, {n.get('laps', 3)} laps.** The independent units are "
        f"{n.get('layouts', 18)} layouts (6 environments × {n.get('densities', 3)} densities) with "
        f"{n.get('seeds', 10)} seeds each; longer drives would give pruning more passes to act on (a fourth lap "
        "enlarges the map effects: docs/results.md, Laps).",
        "**Untuned thresholds.** Every method runs at its default threshold (counter 1, ellipse 0.5 m⁴, "
        "existence from the sensor model); other settings can move the effects.",
    ]
    if study == "thesis":
        specific = [
            "**Known association and injected misses.** Landmarks are recognised by their id, and the misses are "
            "drawn per pass at 10–50 %, not caused by anything in the world; the dynamic study asks the other "
            "questions.",
            "**One filter size.** N = 100 particles throughout; the sensitivity page varies the thresholds only "
            "on 6 environments × 3 seeds at 50 landmarks.",
        ]
    else:
        nees = (f" (median last-lap NEES {n['nees_low']:.0f}–{n['nees_high']:.0f})" if "nees_low" in n else "")
        assoc = (f" (unknown association's accuracy {n['accuracy_75']:.3f} at 75 landmarks against "
                 f"{n['accuracy_25']:.3f} at 25)" if "accuracy_75" in n else "")
        specific = [
            f"**An over-confident filter.** The particle cloud's NEES is far above its 3 degrees of freedom"
            f"{nees}: the pose effects are measured on a filter whose own uncertainty is wrong.",
            f"**Association failures at 75 landmarks.** With unknown association a few seeds of the dense layouts "
            f"close a loop onto a neighbouring landmark{assoc}; those runs dominate some unknown-association rows.",
            "**One severity per scenario.** 30 % vanish or move, 0.5 false detections per scan, Pd = 0.8.",
        ]
    return "\n".join(f"* {line}" for line in common + specific) + "\n"


def uses_summary(tables_dir) -> str:
    """One line per scenario from ``uses_of_negative_information``: which use of negative
    information (edit the map, weigh the particles, both) helps the map and which the pose, with the
    association modes in which it does, and any that hurts."""
    uses = read_table(tables_dir, "uses_of_negative_information").fillna("")
    columns = [c for c in uses.columns if c not in ("scenario", "association", "quantity")]
    lines = []
    for scenario, group in uses.groupby("scenario", sort=False):
        parts = []
        for quantity in ("map", "pose"):
            sub = group[group["quantity"] == quantity]
            said = []
            for word in ("helps", "hurts"):
                found = []
                for use in columns:
                    modes = [r["association"] for r in sub.to_dict("records") if word in str(r[use])]
                    if modes:
                        found.append(f"{use} ({', '.join(modes)})")
                if found:
                    said.append(f"{word}: {'; '.join(found)}")
            parts.append(f"{quantity} — " + (" / ".join(said) if said else "no use changes it"))
        lines.append(f"- **{scenario}**: " + "; ".join(parts) + "\n")
    return "".join(lines)


# --------------------------------------------------------------------------- the README and results.md


def _bullets(folder, findings):
    return lambda root: "".join(f"- {s}\n" for s in findings(Path(root) / folder, page=False))


def _file(path):
    return lambda root: (Path(root) / path).read_text(encoding="utf-8")


def _file_if(path, missing=""):
    """:func:`_file`, or ``missing`` while the file does not exist (a set made before it)."""
    return lambda root: (Path(root) / path).read_text(encoding="utf-8") if (Path(root) / path).is_file() else missing


#: Each study's tables folder and the table whose ``verdict`` column says they were made by the
#: verdict rule (tables made before it cannot be read by the findings).
STUDY_TABLES = {"thesis": ("reports/thesis/tables", "table1"), "dynamic": ("reports/dynamic/tables", "when_it_helps")}

#: The generated sections of the front-door documents: (document, marker name) -> (the study whose
#: tables they come from, what makes the text between the markers from the committed tables).
SECTIONS = {
    ("README.md", "thesis-answer"): ("thesis", _bullets("reports/thesis/tables", thesis_findings)),
    ("README.md", "dynamic-answer"): ("dynamic", _bullets("reports/dynamic/tables", dynamic_findings)),
    ("docs/results.md", "thesis-answer"): ("thesis", _bullets("reports/thesis/tables", thesis_findings)),
    ("docs/results.md", "thesis-table1"): ("thesis", _file("reports/thesis/tables/table1.md")),
    ("docs/results.md", "thesis-claims"): ("thesis", _file("reports/thesis/tables/thesis_vs_reproduction.md")),
    ("docs/results.md", "dynamic-answer"): ("dynamic", _bullets("reports/dynamic/tables", dynamic_findings)),
    ("docs/results.md", "dynamic-verdicts"): ("dynamic", _file("reports/dynamic/tables/answer.md")),
    ("docs/results.md", "dynamic-references"): ("dynamic", _file("reports/dynamic/tables/references.md")),
    ("README.md", "dynamic-uses"): ("dynamic", lambda root: uses_summary(Path(root) / "reports/dynamic/tables")),
    ("README.md", "dynamic-fastslam2"): ("dynamic", lambda root: (
        fastslam2_finding(Path(root) / "reports/dynamic/tables", page=False)
        or "(Not yet run: `make reproduce-dynamic`.)") + "\n"),
    ("docs/results.md", "dynamic-uses"): ("dynamic", _file("reports/dynamic/tables/uses_of_negative_information.md")),
    ("docs/results.md", "dynamic-hypotheses"): ("dynamic", _file("reports/dynamic/tables/miss_term_hypotheses.md")),
    ("docs/results.md", "dynamic-fastslam2"): ("dynamic", _file_if(
        "reports/dynamic/tables/verdict_changes_fastslam2.md", "(Not yet run: `make reproduce-dynamic`.)\n")),
}


def tables_current(study, root=REPOSITORY) -> bool:
    """Whether ``study``'s committed tables were made by the verdict rule (its verdict table has the
    column ``p_verdict``)."""
    folder, name = STUDY_TABLES[study]
    path = Path(root) / folder / f"{name}.csv"
    # ``p_verdict`` (the p that decides) came with the rule; older tables had a ``verdict`` column too.
    return path.is_file() and "p_verdict" in pd.read_csv(path, nrows=0).columns


def markers(name):
    """The two comment lines that enclose a generated section."""
    return (f"<!-- {name}: made from the committed tables by `make answers`; do not edit -->", f"<!-- /{name} -->")


def document_text(document, text, root=REPOSITORY, studies=None) -> str:
    """``text`` (the file ``document``, e.g. ``README.md``) with its generated sections remade.

    ``studies``: remake only the sections of these studies (default: every one), leaving the others
    as they are."""
    for (doc, name), (study, make) in SECTIONS.items():
        if doc != document:
            continue
        begin, end = markers(name)
        if text.count(begin) != 1 or text.count(end) != 1:
            raise ValueError(f"{document}: needs the markers of the section {name!r} once each: {begin} ... {end}")
        if studies is not None and study not in studies:
            continue
        head, rest = text.split(begin, 1)
        _, tail = rest.split(end, 1)
        body = make(root)
        if document.startswith("docs/"):  # links from docs/ go one folder up
            body = re.sub(r"\]\((reports/)", r"](../\1", body)
        text = f"{head}{begin}\n{body}{end}{tail}"
    return text


def documents() -> list:
    """The documents that hold generated sections."""
    return list(dict.fromkeys(doc for doc, _ in SECTIONS))


def main(root=REPOSITORY, log=print) -> int:
    """Rewrite the generated sections of every study whose committed tables are current; a study whose
    tables predate the verdict rule keeps its sections and is named (so that ``make reproduce`` of one
    study does not fail on the other's old tables).  Returns 0."""
    current = [s for s in STUDY_TABLES if tables_current(s, root)]
    for study in STUDY_TABLES:
        if study not in current:
            log(f"answers: the {study} study's tables predate the verdict rule; its sections are left as they are "
                f"(regenerate them: make reproduce{'' if study == 'thesis' else '-' + study})")
    changed = []
    for document in documents():
        path = Path(root) / document
        text = path.read_text(encoding="utf-8")
        new = document_text(document, text, root=root, studies=current)
        if new != text:
            atomic_write_text(path, new)
            changed.append(document)
    log(f"answers: rewrote the generated sections of {', '.join(changed)}" if changed
        else "answers: every generated section is current")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

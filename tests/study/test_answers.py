"""The answers in README.md and docs/results.md are made from the committed tables (one source):
a test fails while a generated section differs from what the tables make, and every interval the
README prints is a row of a committed verdict table."""

from __future__ import annotations

import re
from pathlib import Path

import pandas as pd
import pytest

from fastslam_lite.study import answers

REPOSITORY = Path(__file__).resolve().parents[2]
TRIPLE = re.compile(r"(\d\.\d{3}) \[(\d\.\d{3}), (\d\.\d{3})\]")
#: What a failure says while the committed tables were made before the verdict rule.
STALE = ("the committed tables under reports/ predate the verdict rule (no 'verdict' column): regenerate them with "
         "`make reproduce` and `make reproduce-dynamic` (each ends with `make answers`)")


def _require_current_tables():
    for path in ("reports/thesis/tables/table1.csv", "reports/dynamic/tables/when_it_helps.csv"):
        assert "verdict" in pd.read_csv(REPOSITORY / path, nrows=0).columns, f"{path}: {STALE}"


@pytest.mark.parametrize("document", answers.documents())
def test_the_generated_sections_are_current(document):
    _require_current_tables()
    text = (REPOSITORY / document).read_text(encoding="utf-8")
    assert answers.document_text(document, text) == text, (
        f"{document}: a section made from the tables is stale; run `make answers`")


def _verdict_rows():
    rows = set()
    for path in (REPOSITORY / "reports").glob("*/tables/*.csv"):
        table = pd.read_csv(path)
        if {"ratio", "ratio_low", "ratio_high"} <= set(table.columns):
            rows |= {(f"{r.ratio:.3f}", f"{r.ratio_low:.3f}", f"{r.ratio_high:.3f}") for r in table.itertuples()}
    return rows


def test_every_interval_in_the_readme_is_a_row_of_a_committed_table():
    _require_current_tables()
    text = (REPOSITORY / "README.md").read_text(encoding="utf-8")
    found = TRIPLE.findall(text)
    assert len(found) >= 4
    missing = set(found) - _verdict_rows()
    assert not missing, f"README.md prints intervals no committed table has: {sorted(missing)}"


def test_findings_are_three_to_six_sentences_with_their_evidence():
    _require_current_tables()
    for folder, findings, evidence in (("reports/thesis/tables", answers.thesis_findings, answers.THESIS_EVIDENCE),
                                       ("reports/dynamic/tables", answers.dynamic_findings, answers.DYNAMIC_EVIDENCE)):
        page, readme = findings(REPOSITORY / folder), findings(REPOSITORY / folder, page=False)
        assert 3 <= len(page) <= 6
        for p_text, r_text in zip(page, readme):
            assert re.search(r"\]\(#[a-z0-9-]+\)", p_text), p_text  # linked to a section of its page
            # The page and the README say the same, numbers included; only the links' targets differ.
            strip = lambda t: re.sub(r"\]\([^)]*\)", "]", t)  # noqa: E731
            assert strip(p_text) == strip(r_text)
        targets = {t for _, t in evidence.values()}
        for target in re.findall(r"\]\(([^)#]+)\)", " ".join(readme)):
            assert target in targets and (REPOSITORY / target).is_file(), target


def test_a_section_without_its_markers_is_refused():
    with pytest.raises(ValueError, match="thesis-answer"):
        answers.document_text("README.md", "no markers here")


def test_the_uses_summary_names_what_helps_and_hurts_per_scenario(tmp_path):
    rows = [("clutter", "known", "map", "helps (counter, existence); equivalent (ellipse)", "equivalent", "helps"),
            ("clutter", "unknown", "map", "helps (counter)", "inconclusive", "inconclusive"),
            ("clutter", "known", "pose", "inconclusive", "hurts", "inconclusive"),
            ("clutter", "unknown", "pose", "inconclusive", "inconclusive", "inconclusive"),
            ("static", "known", "map", "equivalent", "equivalent", "equivalent"),
            ("static", "known", "pose", "equivalent", "equivalent", "equivalent")]
    pd.DataFrame(rows, columns=["scenario", "association", "quantity", "edit the map", "weigh the particles",
                                "both"]).to_csv(tmp_path / "uses_of_negative_information.csv", index=False)
    lines = answers.uses_summary(tmp_path).splitlines()
    assert lines == [
        "- **clutter**: map — helps: edit the map (known, unknown); both (known); "
        "pose — hurts: weigh the particles (known)",
        "- **static**: map — no use changes it; pose — no use changes it",
    ]

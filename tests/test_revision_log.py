"""experiments/revision-log.md: every structural change has an entry, and its scores match what ships."""

import csv
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
LOG = ROOT / "experiments" / "revision-log.md"
FITTED = ROOT / "experiments" / "calibrations" / "fitted"
SHIPPED = ("libero-pro-human", "libero-pro-fit-takeover", "libero-pro-fit-distance", "libero-distance-human",
           "libero-pro-human-rerun", "libero-pro-human-goal-choice", "libero-pro-goal-choice-fit-distance",
           "libero-pro-human-goal-choice-3", "libero-pro-human-goal-choice-4", "libero-pro-goal-choice-4-fit-distance",
           "libero-pro-human-goal-choice-5", "libero-pro-human-goal-choice-5-n100")


def sections(text: str) -> dict[str, str]:
    """Each '## ' heading with the text under it."""
    out, heading = {}, None
    for line in text.splitlines():
        if line.startswith("## "):
            heading = line[3:].strip()
            out[heading] = ""
        elif heading is not None:
            out[heading] += line + "\n"
    return out


def table(body: str) -> list[dict[str, str]]:
    """The first markdown table in ``body`` as rows keyed by its header (backticks stripped)."""
    lines = [ln.strip() for ln in body.splitlines() if ln.strip().startswith("|")]
    split = lambda ln: [c.strip().strip("`") for c in ln.strip("|").split("|")]
    header = split(lines[0])
    return [dict(zip(header, split(ln))) for ln in lines[2:]]


def shipped_scores(folder: str) -> dict:
    cells = [r for r in csv.DictReader(open(FITTED / folder / "cells.csv")) if r["metric"] == "success_rate"]
    mae = 100 * sum(abs(float(r["predicted"]) - float(r["study"])) for r in cells) / len(cells)
    return {"success cells": len(cells), "not rejected": sum(int(r["covered"]) for r in cells), "success MAE": mae}


LOG_SECTIONS = sections(LOG.read_text())


@pytest.mark.parametrize("token", ["`near_sight_m`", "`rebind_m`", "`adapt`"])
def test_each_structural_change_named_in_the_brief_has_an_entry_with_its_reason(token):
    entries = [h for h in LOG_SECTIONS if token in h]
    assert entries, f"no entry heading names {token}"
    body = LOG_SECTIONS[entries[0]]
    assert "**Why (as recorded)**" in body and "**Validation results visible**" in body


@pytest.mark.parametrize("folder", SHIPPED)
def test_the_latest_scored_version_of_each_shipped_validation_matches_its_cells(folder):
    rows = [r for r in table(LOG_SECTIONS["All scored versions"]) if r["folder"] == folder]
    assert rows, f"no scored version of {folder}"
    latest, shipped = rows[-1], shipped_scores(folder)
    assert int(latest["success cells"]) == shipped["success cells"]
    assert int(latest["not rejected"]) == shipped["not rejected"]
    assert float(latest["success MAE"]) == round(shipped["success MAE"], 1)

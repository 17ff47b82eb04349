"""What ships is free of one machine's folders and of development history."""

import pathlib
import re
import subprocess

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
# A home, work or temp folder of a machine, as an absolute path (the folder names are spelled apart so
# that this file does not match itself).
MACHINE_PATH = re.compile(r"(?<![\w.~$])/(" + "|".join(["ho" + "me", "wo" + "rk", "t" + "mp", "ro" + "ot", "Us" + "ers",
                                                         "var/fol" + "ders"]) + r")/")
HISTORY = re.compile(r"\b(issue|session) \d+", re.IGNORECASE)  # "LIBERO issue #128" cites another project
TEXT_SUFFIXES = {".py", ".md", ".toml", ".json", ".csv", ".sh", ".txt", ".xml", ".cfg", ".yml", ".yaml", ""}


def tracked_files() -> list[pathlib.Path]:
    try:
        names = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout.split()
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout: the tracked files are not known")
    return [ROOT / n for n in names if (ROOT / n).suffix in TEXT_SUFFIXES and (ROOT / n).is_file()]


def test_no_tracked_file_names_a_machine_folder():
    found = [f"{p.relative_to(ROOT)}:{i}: {m.group(0)}" for p in tracked_files()
             for i, line in enumerate(p.read_text(errors="replace").splitlines(), 1)
             for m in [MACHINE_PATH.search(line)] if m]
    assert not found, "absolute machine paths in tracked files:\n" + "\n".join(found[:20])


def test_docs_and_code_carry_no_development_history():
    """README, docs and code say what is and why; issue and session numbers belong to CHANGELOG's past."""
    shipped = [p for p in tracked_files() if p.name != "CHANGELOG.md" and p.suffix in {".py", ".md", ".toml", ".sh"}]
    found = [f"{p.relative_to(ROOT)}:{i}: {m.group(0)}" for p in shipped
             for i, line in enumerate(p.read_text(errors="replace").splitlines(), 1)
             for m in [HISTORY.search(line)] if m]
    assert not found, "development history in shipped files:\n" + "\n".join(found[:30])


def test_the_checks_match_what_they_look_for():
    assert MACHINE_PATH.search("config at /" + "home/alice/x.toml")
    assert MACHINE_PATH.search('"/' + 'tmp/run5/calibration.json"')
    assert not MACHINE_PATH.search("saps_mjx/data/x.toml") and not MACHINE_PATH.search("$TMPDIR/x")
    assert HISTORY.search("fixed in iss" + "ue 14") and not HISTORY.search("the issue is the speed cap")

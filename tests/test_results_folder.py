"""No result is ever overwritten by another run's: the default folder is kept and the new run goes
beside it, a named --out is refused, and an interrupted run leaves nothing behind."""

import json

import pytest

from saps_mjx.io import results_folder
from saps_mjx.cli import main


def _made(folder, config):
    folder.mkdir(parents=True)
    (folder / "manifest.json").write_text(json.dumps({"config": config}))
    (folder / "episodes.csv").write_text("old\n")


def test_another_configuration_goes_beside_the_default_and_is_refused_at_a_named_out(tmp_path):
    default = tmp_path / "results" / "study"
    _made(default, {"episodes": 5000, "methods": ["a", "b"]})
    new = {"episodes": 4, "methods": ("a",)}
    folder, why = results_folder.choose(None, str(default), new)
    assert folder.parent == default.parent and folder.name.startswith("study-") and "episodes, methods" in why
    assert results_folder.choose(None, str(default), new)[0] == folder  # the same configuration, the same folder
    with pytest.raises(ValueError, match="--out .*holds a run with other episodes, methods.*--overwrite"):
        results_folder.choose(str(default), str(default), new)
    assert results_folder.choose(str(default), str(default), new, overwrite=True)[0] == default
    same = {"episodes": 5000, "methods": ("a", "b")}  # tuples as JSON reads them back: the same run
    with pytest.raises(ValueError, match="holds this configuration's run already, kept as it is.*--overwrite"):
        results_folder.choose(str(default), str(default), same)  # kept: not even the same run goes over it
    assert results_folder.choose(str(default), str(default), same, overwrite=True)[0] == default
    (tmp_path / "notes").mkdir()
    (tmp_path / "notes" / "mine.txt").write_text("x")
    with pytest.raises(ValueError, match="files of no saps-mjx run"):
        results_folder.choose(str(tmp_path / "notes"), "unused", new)


def test_an_interrupted_run_leaves_nothing_and_a_finished_one_replaces_only_its_files(tmp_path):
    out = tmp_path / "out"
    with pytest.raises(KeyboardInterrupt):
        with results_folder.staged(out) as stage:
            (stage / "episodes.csv").write_text("half\n")
            raise KeyboardInterrupt
    assert not out.exists() and list(tmp_path.iterdir()) == []
    _made(out, {"episodes": 1})
    (out / "mine.txt").write_text("kept")
    with results_folder.staged(out) as stage:
        (stage / "episodes.csv").write_text("new\n")
        (stage / "manifest.json").write_text("{}")
    assert (out / "episodes.csv").read_text() == "new\n" and (out / "mine.txt").read_text() == "kept"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_the_newcomers_second_run_leaves_the_first_intact(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    common = ["run", "libero-distance-proxy", "--variants", "nominal", "--backend", "mujoco", "--quiet"]
    assert main(common + ["--episodes", "2", "--methods", "policy,cosine"]) == 0
    first = (tmp_path / "results" / "libero-distance-proxy" / "episodes.csv").read_text()
    assert main(common + ["--episodes", "1", "--methods", "policy"]) == 0
    assert (tmp_path / "results" / "libero-distance-proxy" / "episodes.csv").read_text() == first
    (beside,) = [p for p in (tmp_path / "results").iterdir() if p.name.startswith("libero-distance-proxy-")]
    assert len((beside / "episodes.csv").read_text().splitlines()) == 1 + 1
    assert main(common + ["--episodes", "1", "--out", "results/libero-distance-proxy"]) == 2
    assert (tmp_path / "results" / "libero-distance-proxy" / "episodes.csv").read_text() == first

"""--set KEY=VALUE: one field of a config changed on the command line, checked like the file's own."""

from __future__ import annotations

import pathlib

import pytest

from saps_mjx.io.config_files import apply_setting, read_toml

SWEEP = pathlib.Path(__file__).resolve().parents[1] / "experiments" / "sweeps" / "cosine-k-eps.toml"


def test_values_are_read_as_toml_and_keys_follow_tables_and_arrays():
    config = {"episodes": 10, "screen": {"confidence": 0.95}, "targets": [{"method": "policy"}, {"method": "teleop"}]}
    for setting in ("episodes=20", "screen.confidence=0.9", "targets.1.episodes=5", "name=my-sweep",
                    "methods=[\"policy\", \"cosine\"]", "new.table.flag=true"):
        apply_setting(config, setting)
    assert config["episodes"] == 20 and config["screen"]["confidence"] == 0.9
    assert config["targets"][1] == {"method": "teleop", "episodes": 5}
    assert config["name"] == "my-sweep" and config["methods"] == ["policy", "cosine"]
    assert config["new"] == {"table": {"flag": True}}


@pytest.mark.parametrize("setting, message", [
    ("episodes", "--set episodes: expected KEY=VALUE"),
    ("episodes.x=1", "--set episodes.x: episodes is a value, not a table"),
    ("targets.7.method=policy", "--set targets.7.method: targets is an array of 1; '7' is not an index in [0, 0]"),
])
def test_a_bad_setting_is_a_one_line_error(setting, message):
    with pytest.raises(ValueError) as err:
        apply_setting({"episodes": 10, "targets": [{"method": "policy"}]}, setting)
    assert str(err.value).startswith(message) and "\n" not in str(err.value)


def test_a_setting_changes_the_configs_hash(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text("episodes = 10\n")
    plain, plain_sha = read_toml(path, "sweep")
    changed, changed_sha = read_toml(path, "sweep", settings=["episodes=3"])
    assert (plain["episodes"], changed["episodes"]) == (10, 3) and plain_sha != changed_sha


def test_the_sweep_command_checks_a_set_field_before_any_work(tmp_path, capsys):
    from saps_mjx.cli import main

    out = tmp_path / "sweep"
    assert main(["sweep", str(SWEEP), "--set", "episodes=0", "--out", str(out)]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "episodes" in err[0] and not out.exists()

"""The typed config models: shipped configs parse, every field is described in the JSON Schema an
editor reads, and bad values get one line naming the dotted field and what is allowed."""

import json
import pathlib

import pytest

from saps_mjx.cli import main
from saps_mjx.io.config_files import read_toml
from saps_mjx.io.config_schema import SCHEMAS, json_schema, validated

ROOT = pathlib.Path(__file__).resolve().parents[1]
SHIPPED = {"sweep": sorted((ROOT / "experiments" / "sweeps").glob("*.toml")),
           "calibration": sorted((ROOT / "experiments" / "calibrations").glob("*.toml")),
           "sensitivity": sorted((ROOT / "experiments" / "sensitivity").glob("*.toml"))}


def described(schema: dict) -> list[str]:
    """The properties of every object in ``schema`` that carry no description."""
    objects = [schema, *schema.get("$defs", {}).values()]
    return [f"{o.get('title')}.{name}" for o in objects for name, p in o.get("properties", {}).items()
            if not p.get("description")]


@pytest.mark.parametrize("kind", sorted(SCHEMAS))
def test_every_shipped_config_parses_and_every_field_is_described(kind):
    assert SHIPPED[kind], f"no shipped {kind} config to check"
    for path in SHIPPED[kind]:
        validated(SCHEMAS[kind], read_toml(path, kind)[0])
    schema = json_schema(kind)
    assert schema["additionalProperties"] is False and schema["required"]
    assert described(schema) == []


@pytest.mark.parametrize("kind, config, says", [
    ("sweep", {"scene": "pick", "methods": [{"name": "cosine"}]}, "name: required field is missing"),
    ("sweep", {"name": "s", "scene": "pick", "methods": []}, "methods: must be a non-empty list of [[methods]] tables"),
    ("sweep", {"name": "s", "scene": "pick", "episodes": True, "methods": [{"name": "cosine"}]},
     "episodes: must be"),
    ("sweep", {"name": "s", "scene": "pick", "methods": [{"name": "cosine", "k": {"log": [0, 2, 3]}}]},
     "methods.0.k"),
    ("sweep", {"name": "s", "scene": "pick", "methods": [{"name": "cosine"}], "screen": {"confidence": 1.0}},
     "screen.confidence: must be a number in [0.5, 1)"),
    ("sweep", {"name": "s", "scene": "pick", "methods": [{"name": "cosine"}], "colour": 1},
     "colour: unknown field; allowed: "),
    ("sweep", {"name": "s", "scene": "pick", "methods": [{"name": "cosine"}], "a\nb\u2028" * 30: 1},
     '"a\\nb\\u2028a\\nb\\u2028'),  # a made-up key is quoted, escaped and cut short
    ("sweep", {"name": "s", "scene": "pick", "seed": "x\r" * 200, "methods": [{"name": "cosine"}]},
     "seed: must be"),
    ("sensitivity", {"study": "x", "design": "latin", "factors": [{"name": "k", "low": 1, "high": 2}]},
     "design: must be one of morris, sobol"),
    ("calibration", {"study": "x", "seed": -1, "targets": [{"method": "policy"}],
                     "parameters": [{"name": "policy.x", "low": 0, "high": 1}]}, "seed: must be an integer in [0, 2^31)"),
])
def test_bad_values_get_one_line_naming_the_field(kind, config, says):
    with pytest.raises(ValueError) as caught:
        validated(SCHEMAS[kind], config)
    message = str(caught.value)
    assert says in message and len(message.splitlines()) == 1 and len(message) < 400, message


def test_schema_command_prints_and_writes_the_schema(tmp_path, capsys):
    assert main(["schema", "sensitivity"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed == json_schema("sensitivity") and "factors" in printed["required"]
    assert main(["schema", "sweep", "--out", str(tmp_path / "sweep.json")]) == 0
    assert json.loads((tmp_path / "sweep.json").read_text())["title"] == "saps-mjx sweep config"
    assert main(["schema", "sweep", "--out", str(tmp_path / "missing" / "sweep.json")]) == 2
    err = capsys.readouterr().err
    assert "--out" in err and err.count("\n") == 1


def test_a_typo_and_a_nan_setting_are_refused_in_one_line_naming_the_field(tmp_path, capsys):
    sweep = ROOT / "experiments" / "sweeps" / "cosine-k-eps.toml"
    typo = tmp_path / "typo.toml"
    typo.write_text(sweep.read_text().replace('name = "cosine"', 'name = "cosin"'))
    out = tmp_path / "out"
    for args, field in (([str(typo)], "methods.1.name: unknown method 'cosin'"),
                        ([str(sweep), "--set", "methods.1.k=nan"], "methods.1.k: must be a finite number")):
        assert main(["sweep", *args, "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert field in err and err.count("\n") == 1, err
    assert not out.exists()

"""A user's arbitration rule, end to end: docs/extending.md's example file and sweep, through the CLI."""

import pathlib
import re

import pytest

from saps_mjx.sim import arbitration
from saps_mjx.cli import main
from saps_mjx.io.files import read_csv

EXAMPLE_DOC = pathlib.Path(__file__).resolve().parents[1] / "docs" / "extending.md"


def doc_example() -> tuple[str, str]:
    """The python and toml blocks that follow the doc's user-method marker, as written there."""
    text = EXAMPLE_DOC.read_text().split("<!-- user-method-example", 1)[1]
    python = re.search(r"```python\n(.*?)```", text, re.S).group(1)
    toml = re.search(r"```toml\n(.*?)```", text, re.S).group(1)
    return python, toml


@pytest.fixture
def user_files(tmp_path):
    python, toml = doc_example()
    (tmp_path / "my_rules.py").write_text(python)
    (tmp_path / "push-gate.toml").write_text(toml)
    yield tmp_path
    for name in ("push-gate",):  # leave the registries as the other tests expect them
        if name in arbitration.METHODS:
            arbitration.METHODS.remove(name)
    if "gain" in arbitration.PARAMS:
        arbitration.PARAMS.remove("gain")


def test_a_user_rule_is_swept_from_a_toml_file(user_files, capsys):
    out = user_files / "store"
    rc = main(["--import", str(user_files / "my_rules.py"), "sweep", str(user_files / "push-gate.toml"),
               "--out", str(out), "--quiet", "--backend", "mujoco"])
    assert rc == 0, capsys.readouterr().err
    rows = read_csv(out / "episodes.csv")
    arms = {r["method"] for r in rows}
    assert arms == {"push-gate_gain1", "push-gate_gain30", "policy"}
    assert len(rows) == 3 * 2 * 2  # arms x variants x episodes
    assert {r["gain"] for r in rows if r["method_name"] == "push-gate"} == {1, 30}
    mean_alpha = {a: sum(r["mean_alpha"] for r in rows if r["method"] == a) / 4 for a in arms}
    # a harder gate hands more of the motion to the human: the rule really ran, with its parameter
    assert mean_alpha["push-gate_gain30"] < mean_alpha["push-gate_gain1"] < 1.0 == mean_alpha["policy"]
    assert "push-gate" in (out / "report.md").read_text()


def test_a_user_rule_refuses_parameters_it_does_not_take(user_files, capsys):
    bad = user_files / "bad.toml"
    bad.write_text((user_files / "push-gate.toml").read_text().replace("gain = [1, 30]", "k = [1, 30]"))
    rc = main(["--import", str(user_files / "my_rules.py"), "sweep", str(bad), "--out", str(user_files / "s")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and "methods.0.k" in err
    assert not (user_files / "s").exists()

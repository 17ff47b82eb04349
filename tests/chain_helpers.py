"""Chain-protocol test helpers: a chain version's study and its pre-registration, checked as planned."""

import json
import pathlib

from saps_mjx.experiments import get_study

ROOT = pathlib.Path(__file__).resolve().parents[1]


def assert_one_operator_field_more_and_pre_registered(study: str, base: str, field: str, comparison: str) -> dict:
    """``study`` is ``base`` with the operator field ``field`` on and nothing else changed; its committed
    pre-registration holds its own seed, names the field, its protocol's rule and ``comparison``, and
    both studies' configurations are still the ones registered. Returns the pre-registration."""
    from saps_mjx.analyses.preregistration import seed_of, with_seed
    from saps_mjx.analyses.validate import study_sha256
    from saps_mjx.experiments.calvin import CHAIN_PROTOCOLS

    version, before = (get_study(n).validated() for n in (study, base))
    assert version.operator_params == {**before.operator_params, field: True}
    strip = lambda s: {k: v for k, v in s.to_dict().items() if k not in ("name", "description", "operator_params")}
    assert strip(version) == strip(before)
    found = json.loads((ROOT / "experiments" / "preregistrations" / f"{study}.json").read_text())
    assert with_seed({k: v for k, v in found.items() if k not in ("seed", "sha256", "format")}) == found
    assert found["seed"] == seed_of(found) and found["operator"]["params"][field] is True
    assert found["decides"] == CHAIN_PROTOCOLS[study]["decides"] and found["comparison"]["study"] == comparison
    for name, sha in ((found["study"], found["config_sha256"]),
                      (found["comparison"]["study"], found["comparison"]["config_sha256"])):
        assert study_sha256(get_study(name).replace(episodes=3).validated()) == sha, f"{name} changed since"
    return found


def assert_the_chain_table_carries_the_run(recorded: dict, rows: tuple[tuple[str, str], ...],
                                           human_share: bool = False) -> None:
    """The revision log's chain table row of each (version label, study) holds the kept run's Cosine
    ST-SR and Mean/5 (and, with ``human_share``, its human %), its success and human-share skill, and a
    passing input gate."""
    log = (ROOT / "experiments" / "revision-log.md").read_text().splitlines()
    for version, study in rows:
        row = next(ln for ln in log if ln.startswith(f"| {version} | ") and "| 2026-12-25 |" in ln)
        scored = recorded["scores"][study]
        cosine = next(t for t in scored["table"] if t["method"] == "cosine")
        shown = f"{100 * cosine['st_sr']:.2f}% / {cosine['mean_completed']:.3f}"
        assert (f"{shown} / {cosine['human_pct']:.1f}" if human_share else shown) in row
        assert f"| {scored['skill']['success']['mae']['skill']:+.2f} |" in row
        assert f"| {scored['skill']['human']['mae']['skill']:+.2f} |" in row
        assert scored["input_gate"]["passed"] and row.rstrip(" |").endswith("passes")

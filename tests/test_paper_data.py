"""The data files of saps_mjx/data: the SAPS paper's numbers transcribed from its .tex (checked against
the .tex when it is reachable, against the tables' own means and sums always), the stand-in's
constants as the scenes use them, and the loader's one-line errors for a malformed file."""

import math
import os
import pathlib
import re
import statistics

import numpy as np
import pytest

from saps_mjx.experiments.paper_methods import PAPER_METHODS
from saps_mjx.operators.composable import ComposableParams
from saps_mjx.core import paper_data as pv
from saps_mjx.scenes import get_scene
from saps_mjx.scenes.base import Scene

# The paper's LaTeX source is not shipped; point SAPS_MJX_PAPER_TEX at it to check the transcription.
TEX_ENV = "SAPS_MJX_PAPER_TEX"
TEX = pathlib.Path(os.environ.get(TEX_ENV, "saps-paper.tex"))
needs_tex = pytest.mark.skipif(not TEX.is_file(), reason=f"set {TEX_ENV} to the paper's saps-paper.tex to check the "
                                                         "transcribed numbers against it (the consistency tests run anyway)")


# ---- the paper's numbers against the .tex -------------------------------------------------------
def _tex() -> str:
    return TEX.read_text()


def float_numbers(tex: str) -> dict:
    """The compiled paper's numbering of each fig:/tab: label ("Table A3"): floats counted in source
    order, the counters restarting with "A" at \\appendix."""
    numbers, prefix, counts, kind = {}, "", {"Figure": 0, "Table": 0}, None
    for m in re.finditer(r"\\appendix|\\begin\{(figure\*?|wrapfigure|table\*?)\}|\\caption|\\label\{([^}]*)\}",
                         tex):
        if m.group(0) == "\\appendix":
            prefix, counts = "A", {"Figure": 0, "Table": 0}
        elif m.group(1):
            kind = "Table" if m.group(1).startswith("table") else "Figure"
        elif m.group(0) == "\\caption":
            counts[kind] += 1
        elif m.group(2).startswith(("fig:", "tab:")):
            numbers[m.group(2)] = f"{kind} {prefix}{counts[kind]}"
    return numbers


def tex_table(tex: str, label: str) -> dict[str, list[str]]:
    """The body rows of the tabular in the float labelled ``label``: first cell -> the other cells,
    LaTeX markup removed (``\\textbf{97.4}`` -> ``97.4``, ``$28.1 \\pm 8.8$`` -> ``28.1 +- 8.8``)."""
    at = tex.index(f"\\label{{{label}}}")
    start = tex.rfind("\\begin{table", 0, at)
    body = tex[start:tex.index("\\end{table", at)]
    body = body[body.index("\\begin{tabular"):body.rindex("\\end{tabular")]  # (a header may nest one)
    rows = {}
    for line in re.split(r"\\\\", body):
        line = re.sub(r"\\(toprule|midrule|bottomrule|hline)", "", line)
        cells = [c.strip() for c in line.split("&")]
        if len(cells) < 2:
            continue
        clean = [re.sub(r"\\textbf\{(.*?)\}|\\texttt\{(.*?)\}", lambda m: m.group(1) or m.group(2), c)
                 .replace("\\_", "_").replace("\\pm", "+-").replace("\\%", "").replace("$", "").strip()
                 for c in cells]
        rows[clean[0].splitlines()[-1].strip("{} ")] = clean[1:]  # (the first row's cell starts with the preamble)
    return rows


def value_and_se(cell: str) -> tuple[float, float | None]:
    parts = [float(x) for x in cell.split("+-")]
    return parts[0], (parts[1] if len(parts) > 1 else None)


@needs_tex
def test_libero_pro_tables_match_the_tex():
    tex, data = _tex(), pv.paper_results()["libero_pro"]
    success = tex_table(tex, "tab:libero-pro-success")
    columns = ("policy", "blending", "cosine", "takeover", "teleop")  # the table's column order
    for i, task in enumerate(data["success"]["rows"]):
        assert [float(c) for c in success[task]] == [data["success"]["values"][m][i] for m in columns], task
    assert [float(c) for c in success["Mean"]] == [data["success"]["mean"][m] for m in columns]
    human = tex_table(tex, "tab:libero_pro_human_intervention")
    b = data["intervention"]
    for i, task in enumerate(b["rows"]):
        cells = [value_and_se(c) for c in human[task]]
        assert cells == [(b["values"][m][i], b["sd"][m][i]) for m in ("cosine", "blending", "takeover")], task
    assert [value_and_se(c)[0] for c in human["Mean"]] == [b["mean"][m] for m in ("cosine", "blending", "takeover")]


@needs_tex
def test_calvin_chain_table_matches_the_tex():
    tex, data = _tex(), pv.paper_results()["calvin_chains"]
    table = tex_table(tex, "tab:calvin_chain_n30")
    names = {"policy": "\\pizerofive", "teleop": "\\Teleoperation", "teleop_3x": "\\Teleoperation{} (3x Timeout)",
             "itps": "\\ITPS", "dynaguide": "\\DynaGuide", "cosine": "\\Cosine"}
    for method, name in names.items():
        cells = [float(c) for c in table[name]]
        expected = ([data["st_sr"]["values"][method], data["mean_of_5"]["values"][method]]
                    + data["st_k"]["values"][method]
                    + [data[b]["values"][method] for b in ("ee_path", "timesteps", "human")])
        assert cells == expected, method


@needs_tex
def test_hardware_and_distance_tables_match_the_tex():
    tex, data = _tex(), pv.paper_results()
    real = tex_table(tex, "tab:real_success")
    for i, task in enumerate(("Pick and Place", "Close the Drawer", "Open the Left Cabinet")):
        assert [float(c) for c in real[task]] == [data["hardware"]["success"]["values"][m][i]
                                                  for m in ("policy", "teleop", "blending", "cosine")]
    human = tex_table(tex, "tab:real_completion_intervention_rate")
    b = data["hardware"]["intervention"]
    for i, task in enumerate(("Marker Plate", "Close Drawer", "Open Cabinet")):
        assert [value_and_se(c) for c in human[task]] == [(b["values"][m][i], b["sd"][m][i])
                                                         for m in ("teleop", "blending", "cosine")]
    positions = tex_table(tex, "tab:cream-cheese-positions")
    columns = [[float(c) for c in positions[name]] for name in ("|dX|", "|dY|", "|Distance|")]
    assert [list(t) for t in zip(*columns)] == pv.paper_setup("distance_offsets")


@needs_tex
def test_numbers_from_the_text_appear_in_the_tex():
    """Aggregates the paper states only in its text or captions, quoted as the .tex writes them."""
    tex, data = " ".join(_tex().split()), pv.paper_results()
    quoted = [
        (data["libero_distance"]["success_far"]["values"], {"policy": "drops to $22.9\\%$ success",
                                                             "blending": "$87.9\\%$", "cosine": "$90.0\\%$"}),
        (data["libero_distance"]["policy_trend_r"]["values"], {"policy": "r = -0.800"}),
        (data["libero_distance"]["policy_trend_p"]["values"], {"policy": "p = 0.005"}),
        (data["libero_pro"]["completion_time"]["values"],
         {"blending": "$11.1$s", "cosine": "$13.0$s", "takeover": "$13.2$s", "policy": "$30.7$s", "teleop": "$46.0$s"}),
        (data["calvin_single"]["success"]["values"],
         {"cosine": "averaging 93\\% success", "policy": "45\\%", "itps": "66\\%", "dynaguide": "80\\%"}),
        (data["calvin_single"]["intervention"]["values"], {"itps": "$75.5\\%$", "cosine": "$79.8\\%$"}),
    ]
    for values, snippets in quoted:
        assert set(values) == set(snippets)
        for method, snippet in snippets.items():
            assert snippet in tex, snippet
            assert float(re.search(r"-?\d+(\.\d+)?", snippet).group()) == values[method], (method, snippet)
    for name, snippet in (("eps", "\\epsilon = 0.001"), ("blending_alpha", "\\alpha = 0.5"), ("cosine_k", "k = 6"),
                          ("teleop_speed_cap", "$0.2 m/s$"), ("control_rate", "20 Hz")):
        assert snippet in tex, name


@needs_tex
def test_every_cited_label_exists_and_has_the_number_the_file_gives():
    tex = _tex()
    numbers = float_numbers(tex)
    files = [pv.PAPER_FILE.read_text(), pv.STANDIN_FILE.read_text()]
    labels = set(re.findall(r"\b((?:tab|fig|sec):[A-Za-z0-9_-]+)", "\n".join(files)))
    assert len(labels) >= 12
    for label in labels:
        assert f"\\label{{{label}}}" in tex, label
    cited = re.findall(r"((?:Table|Figure) A?\d+) \(((?:tab|fig):[^)]+)\)", "\n".join(files))
    assert len(cited) >= 10
    for number, label in cited:
        assert numbers[label] == number, (label, number)


def test_float_numbering_counts_in_source_order():
    tex = ("\\begin{table}\\caption{a}\\label{tab:a}\\end{table}\\begin{figure}\\caption{b}\\label{fig:b}"
           "\\end{figure}\\appendix\\begin{table*}\\caption{c}\\label{tab:c}\\end{table*}")
    assert float_numbers(tex) == {"tab:a": "Table 1", "fig:b": "Figure 1", "tab:c": "Table A1"}


# ---- the paper's numbers: internal consistency (no .tex needed) --------------------------------
def test_reported_means_are_the_means_of_the_rows():
    data = pv.paper_results()
    blocks = [data["libero_pro"]["success"], data["libero_pro"]["intervention"], data["hardware"]["success"]]
    for block in blocks:
        assert block["mean"]
        for method, mean in block["mean"].items():
            assert statistics.fmean(block["values"][method]) == pytest.approx(mean, abs=0.051), method


def test_calvin_chain_columns_agree_with_each_other():
    """Mean/5 is the sum of ST-1..5; ST-SR = successes / attempts, where a chain stops at its first
    failure; every ST-k is a whole number of the 30 chains."""
    data = pv.paper_results()["calvin_chains"]
    for method, st in data["st_k"]["values"].items():
        mean5 = data["mean_of_5"]["values"][method]
        assert sum(st) / 100 == pytest.approx(mean5, abs=6e-4), method
        assert 100 * mean5 / (mean5 + 1 - st[-1] / 100) == pytest.approx(data["st_sr"]["values"][method], abs=0.02)
        assert all(abs(s * 30 / 100 - round(s * 30 / 100)) < 0.01 for s in st), method


def test_roles_split_inputs_from_outcomes():
    outcomes = pv.paper_values(role="outcome")
    assert outcomes and {v.method for v in outcomes} == {"takeover", "blending", "cosine"}
    inputs = pv.paper_values(role="input-policy-only") + pv.paper_values(role="input-teleop-pilot")
    assert {v.method for v in inputs} == {"policy", "teleop", "teleop_3x"}
    everything = pv.paper_values()
    assert len(everything) == len(outcomes) + len(inputs) + len(pv.paper_values(role="reference"))
    mugs = [v for v in everything if v.block == "success" and v.row == "task_mugs" and v.study == "libero_pro"]
    assert {v.method: v.value for v in mugs} == {"policy": 0, "blending": 90, "cosine": 100, "takeover": 88,
                                                 "teleop": 100}
    assert all(v.n == 25 and v.unit == "percent" and v.label == "tab:libero-pro-success" for v in mugs)
    cosine_far = [v for v in everything if v.study == "libero_pro" and v.block == "intervention"
                  and v.method == "cosine" and v.row == "swap_bowl"]
    assert [(v.value, v.sd, v.se) for v in cosine_far] == [(44.7, 12.6, 12.6 / 5)]  # sd over n = 25


def test_the_tables_spreads_are_standard_deviations_not_standard_errors():
    """A rate with mean m (in %) over any episodes has a standard deviation of at most sqrt(m (100 - m));
    read as standard errors at the paper's n, the +- of Tables A4 and A5 would exceed it."""
    spread = [v for v in pv.paper_values() if v.sd is not None]
    assert spread and all(v.sd <= math.sqrt(v.value * (100 - v.value)) + 1e-9 for v in spread)
    assert any(v.sd * math.sqrt(v.n) > math.sqrt(v.value * (100 - v.value)) for v in spread)  # as se: impossible


# ---- the stand-in's constants and provenance -----------------------------------------------------
@pytest.mark.parametrize("scene_name", ["libero-pro", "calvin"])
def test_the_scenes_use_the_stand_in_constants_from_the_file(scene_name):
    scene = get_scene(scene_name)
    groups = pv.standin_constants()[scene_name]
    variants = {v.name: v for v in scene.variants}
    members = {"D": [n for n in variants if n.endswith("@D")],
               "chains": [n for n in variants if n.startswith("chain_")]}
    for group, constants in groups.items():
        names = members.get(group, [group])
        assert names and all(n in variants for n in names), group
        for param, value in constants.items():
            assert all(float(variants[n].params[param]) == np.float32(value) for n in names), (group, param)


def test_libero_pro_refuses_a_constant_for_an_unknown_variant(monkeypatch):
    import saps_mjx.scenes.libero_pro as lp
    scene = get_scene("libero-pro")
    shipped = lp.standin()
    monkeypatch.setattr(lp, "standin", lambda: {**shipped, "task_choc": {"confusion": 0.7}})
    with pytest.raises(ValueError, match="libero-pro.task_choc: not a libero-pro variant"):
        scene.make_variants()


def test_paper_setup_is_what_the_code_uses():
    setup = {name: pv.paper_setup(name) for name in ("eps", "blending_alpha", "cosine_k", "teleop_speed_cap",
                                                     "control_rate")}
    methods = {m.name: m for m in PAPER_METHODS}
    assert {m.value("eps") for m in PAPER_METHODS} == {setup["eps"]}
    assert methods["blending"].value("alpha") == setup["blending_alpha"]
    assert methods["cosine"].value("k") == setup["cosine_k"]
    assert ComposableParams().speed == setup["teleop_speed_cap"]
    assert Scene.ctrl_dt == pytest.approx(1 / setup["control_rate"])


def test_provenance_lists_what_each_scene_uses():
    pick = pv.provenance("pick")
    assert [e.name for e in pick if not e.name.startswith("setup.")] == []
    not_stated = {e.name for e in pick if e.kind == "setup-not-stated"}
    assert not_stated == {"setup.keyboard_keys_at_once", "setup.time_limits"}
    departs = {e.name: e.source for e in pick if "; the simulation: " in e.source}
    assert "setup.intervention_definition" in departs and "successful episodes" in departs["setup.intervention_definition"]
    assert "setup.distance_offsets" in {e.name for e in pick}
    lp = pv.provenance("libero-pro")
    assert "setup.distance_offsets" not in {e.name for e in lp}
    standin = {e.name: e for e in lp if not e.name.startswith("setup.")}
    assert len(standin) == 12
    mugs = standin["libero-pro.task_mugs.confusion"]
    assert (mugs.value, mugs.kind) == (0.95, "calibrated-policy-only") and "Table A3" in mugs.source
    assert "probability" in mugs.what
    assert standin["libero-pro.task_drwr_cheese.policy_pull"].kind == "choice"
    every = pv.provenance()
    assert {e.kind for e in every} == set(pv.KINDS)
    assert all(e.source and e.what for e in every)
    assert {e.name for e in every} >= {"calvin.chains.policy_pull", "setup.cosine_k"} | set(standin)


# ---- malformed files -------------------------------------------------------------------------------
def _broken(tmp_path, original: pathlib.Path, old: str, new: str) -> pathlib.Path:
    text = original.read_text()
    assert text.count(old) >= 1, old
    path = tmp_path / original.name
    path.write_text(text.replace(old, new, 1))
    return path


TASK_MUGS = '[libero-pro.task_mugs.confusion]\nvalue = 0.95\nkind = "calibrated-policy-only"\n'


@pytest.mark.parametrize("old, new, message", [
    (TASK_MUGS, TASK_MUGS.replace("0.95", "1.5"), "libero-pro.task_mugs.confusion.value: value 1.5 outside [0, 1]"),
    (TASK_MUGS, TASK_MUGS.replace("0.95", '"high"'), "libero-pro.task_mugs.confusion.value: must be a number"),
    (TASK_MUGS, TASK_MUGS.replace('kind = "calibrated-policy-only"\n', ""),
     "libero-pro.task_mugs.confusion: missing field 'kind'"),
    (TASK_MUGS, TASK_MUGS.replace("calibrated-policy-only", "fitted"), "'fitted' is not one of"),
    ("[libero-pro.task_mugs.confusion]", "[libero-pro.task_mugs.confusionn]",
     "libero-pro.task_mugs.confusionn: unknown parameter"),
    (TASK_MUGS, TASK_MUGS + "units = 1\n", "unknown field 'units'"),
    ("[parameters.confusion]", "[parameters.confusion", "not valid TOML"),
])
def test_a_malformed_standin_file_is_refused_in_one_line(tmp_path, old, new, message):
    path = _broken(tmp_path, pv.STANDIN_FILE, old, new)
    with pytest.raises(ValueError) as error:
        pv.standin_constants(path)
    assert message in str(error.value) and "\n" not in str(error.value)
    assert str(error.value).startswith("scripted_standin.toml: ")


@pytest.mark.parametrize("old, new, message", [
    ("policy = [34, 0, 32,", "policy = [134, 0, 32,",
     "libero_pro.success.values.policy[task_soup_butter]: value 134 outside [0, 100]"),
    ("policy = [34, 0, 32, 0, 10, 26, 16, 6, 4, 22]", "policy = [34, 0, 32]",
     "libero_pro.success.values.policy: must be a list of 10 numbers"),
    ('unit = "s"', 'unit = "seconds"', "libero_pro.completion_time.unit: 'seconds' is not one of"),
    ("policy = 30.7", "policy = -30.7", "libero_pro.completion_time.values.policy: value -30.7 outside [0, inf]"),
    ("cosine = 0.615", "cosin = 0.615", "calvin_chains.ee_path.values.cosin: 'cosin' is not one of"),
    ('source = "Table 1 (tab:calvin_chain_n30), column EE Path (m)"\n', "",
     "calvin_chains.ee_path: missing field 'source'"),
    ("n = 30\n[calvin_chains.ee_path.values]", "n = 0\n[calvin_chains.ee_path.values]",
     "calvin_chains.ee_path.n: must be a positive integer"),
    ('teleop_3x = "input-teleop-pilot"', 'teleop_3x = "pilot"', "roles.teleop_3x: 'pilot' is not one of"),
    ("[hardware.success.mean]\nblending = 93.3", "[hardware.success.mean]\nblending = 93.3\ntakeover = 90",
     "hardware.success.mean.takeover: has no values"),
    ('what = "the operator\'s speed cap, m/s"\n', "", "setup.teleop_speed_cap: missing field 'what'"),
])
def test_a_malformed_paper_file_is_refused_in_one_line(tmp_path, old, new, message):
    path = _broken(tmp_path, pv.PAPER_FILE, old, new)
    with pytest.raises(ValueError) as error:
        pv.paper_results(path)
    assert message in str(error.value) and "\n" not in str(error.value)


def test_unknown_names_are_refused():
    with pytest.raises(ValueError, match="role: 'outcomes' is not one of"):
        pv.paper_values(role="outcomes")
    with pytest.raises(ValueError, match="setup: unknown entry 'offsets'"):
        pv.paper_setup("offsets")
    with pytest.raises(ValueError, match="cannot read"):
        pv.paper_results("/nonexistent/saps_paper_results.toml")


def test_the_shipped_files_load():
    assert pv.standin_constants()["libero-pro"]["task_soup_butter"] == {"confusion": 0.65}
    assert pv.standin_constants()["calvin"]["chains"] == {"policy_pull": 3.0, "confusion": 0.15}
    assert not math.isnan(pv.paper_results()["libero_distance"]["policy_trend_r"]["values"]["policy"])

"""sensitivity.md: the answer (which inputs matter, the recommendation's stability), the plot and the
caveat before the design and the index tables; the page has no raw markdown (synthetic rows: no physics)."""

from __future__ import annotations

import numpy as np
import pytest

from saps_mjx.analyses import sensitivity as S
from saps_mjx.reports.page import write_html_beside
from saps_mjx.reports.sensitivity_report import bar_plot, markdown
from tests.browser import chromium, page_as_read
from tests.test_sensitivity import config, synthetic_rows


@pytest.fixture(scope="module")
def record():
    c = config(outputs=["success_rate"], budget=0.5)
    X = S.design_points(c)
    stability_x = np.array([[0.1], [0.12], [0.6], [0.6]])
    stability_rows = [synthetic_rows(c, [12.0, x[0]]) for x in stability_x]
    return {"study": "libero-distance-proxy", "scene": "pick", "design": c.design, "confidence": c.confidence,
            "resamples": c.resamples, "outputs": list(c.outputs), "methods": ["cosine", "policy"],
            "episodes_per_cell": c.study.episodes, "seed": 0,
            "factors": [{"name": f.name, "kind": f.kind, "nuisance": f.nuisance, "low": f.low, "high": f.high,
                         "nominal": f.low} for f in c.factors],
            "indices": S.analyse(c, X, [synthetic_rows(c, x) for x in X]),
            "stability": S.stability(c, stability_rows[0], stability_x, stability_rows),
            "cost": {"episodes": 1000, "points": len(X) + 5, "wall_s": 10.0, "backend": "mujoco", "batch_size": 64,
                     "compile_s": 2.0}, "machine": {"device": "cpu"}}


def test_the_report_opens_with_what_matters_the_stability_and_the_caveat(record):
    md = markdown(record, S.SOBOL_MATTERS)
    answer = md.split("\n## ", 2)[1]
    assert answer.startswith("Answer\n")
    assert "- success_rate: cosine: k; policy: policy.speed" in answer
    assert "the recommendation within an intervention budget of 50% is **cosine**" in answer
    assert "![sensitivity](sensitivity.png)" in answer and "Simulated operators, not people" in answer
    assert "|---" not in answer  # the tables come after
    assert md.index("## What ran") < md.index("## success_rate") < md.index("## Stability of the recommendation")


def test_the_page_renders_with_no_raw_markdown_and_its_plot(record, tmp_path):
    (tmp_path / "sensitivity.png").write_bytes(bar_plot(record))
    (tmp_path / "sensitivity.md").write_text(markdown(record, S.SOBOL_MATTERS))
    driver = chromium()
    try:
        seen = page_as_read(driver, write_html_beside(tmp_path / "sensitivity.md"))
    finally:
        driver.quit()
    assert not [m for m in ("**", "|---", "](", "<details") if m in seen["text"]]
    assert [(alt, loaded, width > 0) for alt, loaded, width in seen["images"]] == [("sensitivity", True, True)]

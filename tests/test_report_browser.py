"""Every report kind's report.html opened in headless Chromium: no raw markdown shows, every image loads."""

from __future__ import annotations

import pytest

from saps_mjx.analyses import screen
from saps_mjx.reports import run_report, sweep_report
from tests.browser import chromium, missing, page_as_read
from tests.sweep_helpers import synthetic_sweep
from tests.test_run_report import MANIFEST as RUN_MANIFEST
from tests.test_run_report import OFFSET_VARIANTS, synthetic_rows
from tests.test_screen import run_screen

if missing():  # only where the browser cannot be installed; CI installs it (.ci/run)
    pytest.skip(missing(), allow_module_level=True)

RAW_MARKDOWN = ("**", "|---", "](", "![", "\n# ", "\n## ", "<details", "<summary")


@pytest.fixture(scope="module")
def browser():
    driver = chromium()
    yield driver
    driver.quit()


@pytest.fixture(scope="module")
def pages(tmp_path_factory):
    sweep_out = tmp_path_factory.mktemp("sweep")
    sweep_report.write_sweep_report(sweep_out, synthetic_sweep(), {"sweep": "k-eps-grid", "seed": 7}, budget=0.3)
    run_out = tmp_path_factory.mktemp("run")
    run_report.write_report(run_out, synthetic_rows(variants=OFFSET_VARIANTS), RUN_MANIFEST)
    screen_out = tmp_path_factory.mktemp("screen") / "s"
    runner, _ = run_screen(screen_out)  # rounds of a stand-in roller: the screen's own code, no physics
    record = {"study": "tiny", "scene": "pick", "budget": runner.config.budget, "schedule": list(runner.config.rounds),
              "confidence": runner.config.confidence, **runner.run()}
    screen.write(screen_out, record, runner.rows, {"study": "tiny"})
    return {"sweep": sweep_out / "report.html", "run": run_out / "report.html", "screen": screen_out / "screen.html"}


@pytest.mark.parametrize("kind", ["sweep", "run", "screen"])
def test_page_shows_no_raw_markdown_and_every_image_loads(browser, pages, kind):
    seen = page_as_read(browser, pages[kind])
    text = "\n" + seen["text"]
    assert [m for m in RAW_MARKDOWN if m in text] == [], kind
    assert seen["images"], kind
    assert [alt for alt, loaded, width in seen["images"] if not (loaded and width > 0)] == [], kind


@pytest.mark.parametrize("kind", ["sweep", "run", "screen"])
def test_page_opens_with_the_answer_and_the_caveat_above_any_table(browser, pages, kind):
    seen = page_as_read(browser, pages[kind], open_details=False)
    text = seen["text"]
    assert "\nAnswer\n" in text and "Simulated operators, not people." in text
    assert text.index("Answer") < text.index("Simulated operators") < text.index("What ran")


CELL_HEIGHTS = "return Array.from(document.querySelectorAll('td')).map(td => td.getBoundingClientRect().height);"


@pytest.mark.parametrize("kind", ["sweep", "run"])
def test_table_cells_stay_on_one_line(browser, pages, kind):
    page_as_read(browser, pages[kind])  # tables opened
    heights = browser.execute_script(CELL_HEIGHTS)
    assert heights and max(heights) < 1.5 * min(heights)  # "b / c", intervals and p-values do not wrap

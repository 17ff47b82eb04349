"""The pilot page's view rate and key-to-draw latency in headless Chromium (a benchmark, not a test).

A teleop episode of the study is served in real time (control at the scene's 20 Hz) and opened in
headless Chromium; the script presses Start, then holds a motion key for ``--hold`` seconds and lets go
``--presses`` times. The page itself records when each step's status arrived, when each frame with new
poses was drawn (or, with ``--view jpeg``, each server frame was shown) and, for each press, the time
from the keydown event to the end of drawing the first frame of a step the key drove (the robot moving
on the screen, short of the display's own refresh). Prints the control rate the page received, the
frames/s drawn, the longest gap between frames and the latencies' median and 90th percentile.

    python scripts/bench_pilot.py                      # 3-D view, 800x600, 6 presses
    python scripts/bench_pilot.py --view jpeg          # the server-rendered JPEG frames, for comparison
    python scripts/bench_pilot.py --screenshots docs/images   # also the page's pictures for the docs
"""

from __future__ import annotations

import argparse
import json
import pathlib
import shutil
import tempfile
import time

import numpy as np

from saps_mjx.cli.common import offscreen_gl

offscreen_gl()  # before mujoco is imported: --view jpeg renders offscreen, as the command does

from saps_mjx import pilot  # noqa: E402
from saps_mjx.experiments import get_study  # noqa: E402

TOKEN = "bench"


def browser(width: int, height: int):
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = shutil.which("chromium") or "/usr/bin/chromium"
    for arg in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--enable-unsafe-swiftshader",
                f"--window-size={width},{height}"):
        options.add_argument(arg)
    return webdriver.Chrome(service=Service(shutil.which("chromedriver") or "/usr/bin/chromedriver"), options=options)


def wait_for(driver, script: str, timeout: float = 120.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = driver.execute_script(script)
        if value:
            return value
        time.sleep(0.05)
    raise SystemExit(f"bench_pilot: the page never gave {script!r}")


def summary(stats: dict, started_ms: float) -> dict:
    steps = np.array([t for t in stats["stepTimes"] if t >= started_ms])
    drawn = np.array([t for t in stats["drawTimes"] if t >= started_ms])
    span_s = (steps[-1] - steps[0]) / 1000 if len(steps) > 1 else float("nan")
    gaps = np.diff(drawn) if len(drawn) > 1 else np.array([float("nan")])
    lat = np.array(stats["latencies"], float)
    return {"control_hz": (len(steps) - 1) / span_s, "frames_per_s": (len(drawn) - 1) / ((drawn[-1] - drawn[0]) / 1000),
            "longest_gap_ms": float(gaps.max()), "frames": int(len(drawn)), "steps": int(len(steps)),
            "latency_ms_median": float(np.median(lat)) if len(lat) else None,
            "latency_ms_p90": float(np.percentile(lat, 90)) if len(lat) else None, "presses": int(len(lat)),
            "draw_ms_median": float(np.median(stats["renderMs"])) if stats["renderMs"] else None}


def main(argv=None) -> int:
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.keys import Keys

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--view", choices=pilot.VIEWS, default="3d")
    parser.add_argument("--presses", type=int, default=6)
    parser.add_argument("--hold", type=float, default=0.6, help="seconds each press is held")
    parser.add_argument("--window", default="1280x800", help="browser window, WIDTHxHEIGHT (the view is 800x600)")
    parser.add_argument("--screenshots", metavar="DIR",
                        help="save the start screen (pilot-start.png) and the page mid-press (pilot.png) there")
    args = parser.parse_args(argv)
    width, height = (int(v) for v in args.window.split("x"))
    study = get_study("libero-distance")
    plan = pilot.session_plan(["teleop"], ["nominal"], 1, 0, 0, "teleop")
    out = tempfile.mkdtemp(prefix="bench-pilot-")
    app = pilot.make_app(lambda e: pilot.PilotEpisode(study, e.method, e.variant, e.episode), plan, out,
                         token=TOKEN, view=args.view, countdown_s=1)
    with pilot.BackgroundServer(app) as server, browser(width, height) as driver:
        driver.get(server.url("/", TOKEN))
        wait_for(driver, "return window.pilotStats && window.pilotStats.ready")
        if args.screenshots:
            time.sleep(1.0)  # the scene's first frame
            driver.save_screenshot(str(pathlib.Path(args.screenshots) / "pilot-start.png"))
        driver.find_element("id", "start").click()
        wait_for(driver, "return window.pilotStats.steps > 10")
        started = driver.execute_script("return performance.now()")
        keys = (Keys.ARROW_RIGHT, Keys.ARROW_LEFT)  # back and forth, so the arm stays inside its workspace
        for i in range(args.presses):
            ActionChains(driver).key_down(keys[i % 2]).perform()
            time.sleep(args.hold)
            if args.screenshots and i == args.presses - 1:
                driver.save_screenshot(str(pathlib.Path(args.screenshots) / "pilot.png"))
            ActionChains(driver).key_up(keys[i % 2]).perform()
            time.sleep(args.hold)
        stats = driver.execute_script("return window.pilotStats")
        driver.find_element("id", "stop").click()
        wait_for(driver, "return window.pilotStats.lastEnd")
    shutil.rmtree(out, ignore_errors=True)
    result = {"view": args.view, "window": args.window, **summary(stats, started)}
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

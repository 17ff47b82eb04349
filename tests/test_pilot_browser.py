"""The participant's page in a real browser (headless Chromium through chromedriver): a whole short
session as a person runs it -- the token, the start screen, the countdown, held keys moving the
robot, an episode ending and replaying, a second tab and another site's page refused, a stubbed
gamepad driving, a reload resuming -- and a watch-and-flag session recording the flag. Episodes are
cut to their shortest time limit so the session takes seconds."""

import json
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from saps_mjx import pilot
from saps_mjx.experiments import get_study

from tests.browser import CHROMEDRIVER, CHROMIUM, missing  # noqa: E402

if missing():  # only where the browser cannot be installed; CI installs it (.ci/run)
    pytest.skip(missing(), allow_module_level=True)
from selenium import webdriver  # noqa: E402  (the test extra installs it; only a missing browser skips)

# Driven episodes are stopped with the page's button, well within pick's 24 s (the study the other
# pilot tests drive, so its programs come from the suite's compilation cache); a watch episode runs
# out its time limit, cut to 0.3 of the study's (3.6 s), time to press and let go of the flag.
STUDY = get_study("libero-distance")
WATCH_STUDY = STUDY.replace(time_limit_scale=0.3)
TOKEN = "a-browser-test-token"
COUNTDOWN_S = 1  # one "1" on the screen: the countdown is there, and costs a second an episode


def browser():
    """Headless Chromium driven through the system's chromedriver (never a downloaded one)."""
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for arg in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--enable-unsafe-swiftshader",
                "--window-size=1000,700"):
        options.add_argument(arg)
    return webdriver.Chrome(service=Service(CHROMEDRIVER), options=options)


def wait_for(driver, script, timeout=30.0):
    """The first truthy value of ``script`` (JavaScript returning a value) within ``timeout`` seconds."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = driver.execute_script(script)
        if value:
            return value
        time.sleep(0.05)
    last = driver.execute_script("const s = window.pilotStats || {}; return JSON.stringify([s.lastStep, s.lastEnd])")
    raise AssertionError(f"the page never gave {script!r} in {timeout} s; its last step and end: {last[:300]}")


def stats(driver, field):
    return driver.execute_script(f"return window.pilotStats && window.pilotStats.{field}")


def start_episode(driver, position):
    """Wait for the start screen of episode ``position``, press Start and wait out the countdown."""
    wait_for(driver, f"const r = window.pilotStats && window.pilotStats.ready; return r && r.position === {position}")
    seen = {"start_text": driver.find_element("id", "overlay-text").text,
            "success_text": driver.find_element("id", "overlay-success").text}
    steps_before = stats(driver, "steps")
    driver.find_element("id", "start").click()
    seen["countdown"] = driver.find_element("id", "countdown-number").text
    seen["steps_during_countdown"] = stats(driver, "steps") - steps_before
    return seen


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    """One browser, one driving session of three tiny teleop episodes and one watch-and-flag session;
    what the page showed and did at each point."""
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.keys import Keys

    out = tmp_path_factory.mktemp("browser")
    watch_out = tmp_path_factory.mktemp("watch")
    plan = pilot.session_plan(["teleop"], ["nominal"], 3, 0, 0, "teleop")
    drive = lambda e: pilot.PilotEpisode(STUDY, e.method, e.variant, e.episode)
    app = pilot.make_app(drive, plan, out, token=TOKEN, countdown_s=COUNTDOWN_S)
    watch_plan = pilot.session_plan(["policy"], ["nominal"], 1, 0, 0, "policy")
    watch = lambda e: pilot.PilotEpisode(WATCH_STUDY, e.method, e.variant, e.episode, watch=True)
    watch_app = pilot.make_app(watch, watch_plan, watch_out, token=TOKEN, countdown_s=COUNTDOWN_S)
    seen = {}
    with ThreadPoolExecutor(2) as pool:  # both sessions' programs compiled while the browser starts
        warm = [pool.submit(lambda: make(entry).close()) for make, entry in ((drive, plan[0]), (watch, watch_plan[0]))]
        server, watch_server, driver = pilot.BackgroundServer(app), pilot.BackgroundServer(watch_app), browser()
        [w.result() for w in warm]
    with server, watch_server, driver:
        driver.get(server.url("/"))  # no token
        seen["no_token_page"] = driver.find_element("tag name", "body").text
        driver.get(server.url("/", TOKEN))
        wait_for(driver, "return window.pilotStats && window.pilotStats.ready")
        seen["keys_shown"] = driver.find_element("id", "drive-help").text
        seen["first"] = start_episode(driver, 1)
        start_tcp = stats(driver, "ready.tcp")
        ActionChains(driver).key_down(Keys.ARROW_UP).perform()
        wait_for(driver, "const s = window.pilotStats.lastStep; return s && s.active && s.step > 20")
        seen["who_driving"] = driver.find_element("id", "who").text
        seen["moved"] = np.subtract(stats(driver, "lastStep.tcp"), start_tcp)
        ActionChains(driver).key_up(Keys.ARROW_UP).perform()
        driver.find_element("id", "stop").click()
        seen["first_end"] = wait_for(driver, "return window.pilotStats.lastEnd")
        seen["end_title"] = driver.find_element("id", "overlay-title").text

        # a second tab while the first holds the session
        first_tab = driver.current_window_handle
        driver.switch_to.new_window("tab")
        driver.get(server.url("/", TOKEN))
        seen["second_tab"] = wait_for(driver, "return window.pilotStats && window.pilotStats.refused")
        seen["second_tab_title"] = driver.find_element("id", "overlay-title").text
        driver.close()
        driver.switch_to.window(first_tab)

        # a page of another site (the watch server's origin) tries the socket with the right token
        driver.switch_to.new_window("tab")
        driver.get(watch_server.url("/page/pilot.css"))
        seen["other_site"] = driver.execute_async_script(
            "const done = arguments[arguments.length - 1];"
            f"const ws = new WebSocket('ws://127.0.0.1:{server.port}/ws?token={TOKEN}');"
            "let opened = false; ws.onopen = () => { opened = true; };"
            "ws.onclose = () => done(opened ? 'opened' : 'refused');")
        driver.close()
        driver.switch_to.window(first_tab)
        seen["traces_after_refusals"] = sorted(p.name for p in out.iterdir())

        # the next episode, driven by a stubbed gamepad: left stick pushed fully right
        driver.find_element("id", "next").click()
        driver.execute_script(
            "const pad = {connected: true, axes: [1, 0, 0, 0], buttons: Array.from({length: 17}, () => ({value: 0}))};"
            "navigator.getGamepads = () => [pad];")
        start_episode(driver, 2)
        pad_start = stats(driver, "ready.tcp")
        wait_for(driver, "const s = window.pilotStats.lastStep; return s && s.active && s.step > 8")
        seen["pad_moved"] = np.subtract(stats(driver, "lastStep.tcp"), pad_start)
        driver.execute_script("navigator.getGamepads = () => [];")
        driver.find_element("id", "stop").click()
        seen["second_end"] = wait_for(driver, "const e = window.pilotStats.lastEnd; return e.position === 2 && e")

        # the third episode, cut off by a reload: the reloaded page drives it again from its start
        driver.find_element("id", "next").click()
        start_episode(driver, 3)
        wait_for(driver, "return window.pilotStats.steps > 5")
        driver.refresh()
        seen["resumed"] = wait_for(driver, "return window.pilotStats && window.pilotStats.ready")
        start_episode(driver, 3)
        seen["drawn"] = wait_for(driver, "const s = window.pilotStats; return s.steps > 0 && s.drawn > 2 && s.drawn")
        driver.find_element("id", "stop").click()
        seen["third_end"] = wait_for(driver, "const e = window.pilotStats.lastEnd; return e && e.position === 3 && e")
        driver.find_element("id", "next").click()
        wait_for(driver, "return document.getElementById('overlay-title').textContent.includes('complete')")

        # watch and flag: hold Space a while, then let go
        driver.get(watch_server.url("/", TOKEN))
        wait_for(driver, "return window.pilotStats && window.pilotStats.ready")
        seen["watch_help"] = driver.find_element("id", "watch-help").text
        start_episode(driver, 1)
        wait_for(driver, "return window.pilotStats.steps > 5")
        ActionChains(driver).key_down(Keys.SPACE).perform()
        seen["flag_shown"] = wait_for(driver, "const s = window.pilotStats.lastStep; return s && s.flag && "
                                              "document.getElementById('flag').textContent")
        wait_for(driver, "return window.pilotStats.steps > 30")
        ActionChains(driver).key_up(Keys.SPACE).perform()
        seen["watch_end"] = wait_for(driver, "return window.pilotStats.lastEnd")
        seen["watch_end_title"] = driver.find_element("id", "overlay-title").text
    return out, watch_out, plan, seen


def test_the_page_needs_the_token_and_opens_on_a_start_screen_with_a_countdown(session):
    _, _, _, seen = session
    assert seen["no_token_page"].startswith("token: missing or wrong")
    first = seen["first"]
    assert "on your own" in first["start_text"]  # teleop: nothing helps
    assert first["success_text"].startswith("Success is the task done within 24 s: ")
    assert first["countdown"] == "1" and first["steps_during_countdown"] == 0  # the clock waits for it
    for shown in ("W or ↑", "S or ↓", "A or ←", "D or →", "Q / E", "Space"):
        assert shown in seen["keys_shown"]


def test_held_keys_move_the_robot_and_the_episode_ends_and_replays(session):
    out, _, _, seen = session
    moved = seen["moved"]
    assert moved[0] < -0.02 and abs(moved[1]) < 0.3 * abs(moved[0])  # up arrow: away from the camera, -x
    assert seen["who_driving"] == "The robot is following you"
    end = seen["first_end"]
    assert (end["outcome"], end["trace"]) == ("stopped", "episode-0000.parquet")
    assert seen["end_title"] == "Episode ended"
    assert pilot.replay(out / end["trace"]).matched


def test_a_second_tab_and_another_site_are_refused_and_leave_the_traces(session):
    _, _, _, seen = session
    assert "another page (or tab) is driving this session" in seen["second_tab"]
    assert seen["second_tab_title"] == "This page cannot drive"
    assert seen["other_site"] == "refused"
    assert seen["traces_after_refusals"] == ["episode-0000.parquet", "manifest.json"]


def test_a_stubbed_gamepad_drives_and_a_reload_resumes_the_episode(session):
    out, _, plan, seen = session
    assert seen["pad_moved"][1] > 0.02  # the stick pushed right: to the camera's right, +y, as D
    assert seen["second_end"]["outcome"] == "stopped"
    _, _, columns = pilot.read_trace(out / seen["second_end"]["trace"])
    assert any(axes[:2] == [1.0, 0.0] for axes in columns["gamepad_axes"])
    assert (seen["resumed"]["position"], seen["third_end"]["trace"]) == (3, "episode-0002-2.parquet")
    manifest = json.loads((out / "manifest.json").read_text())
    assert [e["outcome"] for e in manifest["episodes"]] == ["stopped", "stopped", "interrupted", "stopped"]
    assert pilot.next_entry(plan, out) is None and seen["drawn"] > 2  # the reloaded page draws the robot too


def test_watch_and_flag_in_the_browser_records_the_flag(session):
    _, watch_out, _, seen = session
    import pyarrow.parquet as pq

    assert "Hold Space" in seen["watch_help"] and seen["flag_shown"] == "you would step in"
    end = seen["watch_end"]
    assert end["watch"] and end["outcome"] == "ended"  # its time limit ended it
    assert seen["watch_end_title"] == "Episode watched"
    flags = pq.read_table(watch_out / end["trace"], columns=["flag"]).column("flag").to_numpy()
    onsets = np.flatnonzero(flags[1:] & ~flags[:-1]) + 1
    assert flags.any() and not flags[:5].any() and len(onsets) == 1  # held once, after the start
    assert pilot.replay(watch_out / end["trace"]).matched

"""report.html as a reader sees it: a headless Chromium through Selenium, with the system's driver.

Chromium and chromedriver come from the system (``apt-get install -y chromium chromium-driver``);
their paths are set here so Selenium never downloads a browser of its own.
"""

from __future__ import annotations

import os
import pathlib
import shutil

CHROMIUM = os.environ.get("SAPS_MJX_CHROMIUM") or shutil.which("chromium") or "/usr/bin/chromium"
CHROMEDRIVER = os.environ.get("SAPS_MJX_CHROMEDRIVER") or shutil.which("chromedriver") or "/usr/bin/chromedriver"
WINDOW = (1280, 900)  # CSS pixels: a laptop screen


def missing() -> str:
    """Why the browser tests cannot run here ("" when Chromium and its driver are installed)."""
    absent = [path for path in (CHROMIUM, CHROMEDRIVER) if not pathlib.Path(path).is_file()]
    return (f"the browser tests need {' and '.join(absent)}: apt-get install -y chromium chromium-driver"
            if absent else "")


def chromium(width: int = WINDOW[0], height: int = WINDOW[1]):
    """A headless Chromium driver; the caller quits it."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    if missing():
        raise RuntimeError(missing())
    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    # --no-sandbox: Chromium refuses to start as root with its sandbox (containers, CI)
    for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                 f"--window-size={width},{height}"):
        options.add_argument(flag)
    return webdriver.Chrome(service=Service(executable_path=CHROMEDRIVER), options=options)


OPEN_ALL = "document.querySelectorAll('details').forEach(d => d.open = true);"
IMAGES = "return Array.from(document.images).map(i => [i.alt, i.complete, i.naturalWidth]);"


def page_as_read(driver, page: pathlib.Path, *, open_details: bool = True) -> dict:
    """What a reader sees of ``page``: its visible text (collapsed parts opened first) and, per
    image, (alt, loaded, natural width)."""
    from selenium.webdriver.common.by import By

    driver.get(pathlib.Path(page).resolve().as_uri())
    if open_details:
        driver.execute_script(OPEN_ALL)
    return {"text": driver.find_element(By.TAG_NAME, "body").text,
            "images": driver.execute_script(IMAGES),
            "closed_details": driver.execute_script("return document.querySelectorAll('details:not([open])').length;")}

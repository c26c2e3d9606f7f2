"""A participant plays a whole session by clicking, in headless Chromium (Debian's
chromium and chromium-driver, through selenium), on a phone-sized screen and with
the keyboard. The steps are then in the database and in the export, and `learn`
reads the export. MOMDP_SCREENSHOTS=DIR also saves a screenshot of each page."""
from __future__ import annotations

import os
import shutil
import signal
from pathlib import Path

import pytest

from momdp_gen.web import loadtest

from tests.helpers import POLICIES as POL

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
DRIVER = shutil.which("chromedriver")

pytestmark = pytest.mark.skipif(CHROMIUM is None or DRIVER is None,
                                reason="needs Debian's chromium and chromium-driver (apt install chromium "
                                       "chromium-driver)")


@pytest.fixture(scope="module")
def selenium_mod():
    return pytest.importorskip("selenium", reason="needs selenium (pip install '.[test]')")


def make_driver(width, height):
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    os.environ.setdefault("SE_AVOID_STATS", "true")
    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
              f"--window-size={width},{height}", "--hide-scrollbars", "--force-device-scale-factor=1",
              "--disable-extensions", "--no-first-run", "--lang=en-US"):
        opts.add_argument(a)
    try:
        return webdriver.Chrome(service=Service(DRIVER), options=opts)
    except Exception as err:  # a broken browser install: say why, do not fail the suite
        pytest.skip(f"Chromium would not start: {str(err).splitlines()[0][:200]}")


class Shots:
    def __init__(self, driver):
        self.driver = driver
        folder = os.environ.get("MOMDP_SCREENSHOTS")
        self.folder = Path(folder) if folder else None
        if self.folder:
            self.folder.mkdir(parents=True, exist_ok=True)

    def take(self, name):
        """The whole page, as a participant scrolls it (Chromium's full-page capture)."""
        if self.folder is None:
            return
        import base64
        d = self.driver
        w, h = d.execute_script("return [document.documentElement.clientWidth, "
                                "document.documentElement.scrollHeight]")
        shot = d.execute_cdp_cmd("Page.captureScreenshot", {
            "format": "png", "captureBeyondViewport": True,
            "clip": {"x": 0, "y": 0, "width": w, "height": h, "scale": 1}})
        (self.folder / f"{name}.png").write_bytes(base64.b64decode(shot["data"]))


def wait_stale(driver, element):
    """Until the page that held `element` is gone. Chromedriver may say so with a stale
    element error or, mid-navigation, with "does not belong to the document"."""
    from selenium.common.exceptions import StaleElementReferenceException, WebDriverException
    from selenium.webdriver.support.ui import WebDriverWait

    def gone(_):
        try:
            element.is_enabled()
            return False
        except StaleElementReferenceException:
            return True
        except WebDriverException as err:
            if "does not belong to the document" in str(err):
                return True
            raise
    WebDriverWait(driver, 20).until(gone)


def click_and_wait(driver, element):
    element.click()
    wait_stale(driver, element)


@pytest.mark.long
def test_a_participant_plays_a_whole_session_by_clicking(selenium_mod, tmp_path):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys

    from momdp_gen import learn
    from momdp_gen.web import export
    from momdp_gen.web.db import Store
    study = tmp_path / "study.toml"
    study.write_text(f"""title = "Carrying a table with a robot"
rounds = 2
max_steps = 30
[[condition]]
name = "compliance"
model = "{POL / 'compliance.pomdpx'}"
policy = "{POL / 'compliance.policy'}"
""")  # the default questionnaire: the paper's trust rating after each round, a comment at the end
    url = f"sqlite:///{tmp_path / 'study.db'}"
    proc, port = loadtest.start_server(study, url)
    base = f"http://127.0.0.1:{port}"
    driver = make_driver(390, 844)  # a phone
    shots = Shots(driver)
    clicks = 0
    try:
        driver.get(base + "/?PROLIFIC_PID=worker42")
        shots.take("1-consent")
        driver.find_element(By.ID, "agree").click()
        click_and_wait(driver, driver.find_element(By.ID, "start"))
        assert driver.current_url.endswith("/instructions")
        shots.take("2-instructions")
        driver.find_element(By.CSS_SELECTOR, "input[name=goal][value=goal2]").click()
        click_and_wait(driver, driver.find_element(By.ID, "begin"))
        shots.take("3-task-start")
        bubble_shot = False
        for _ in range(120):
            if driver.current_url.endswith("/play"):
                if driver.find_elements(By.ID, "new-round"):
                    shots.take("5b-task-round2")
                if clicks == 2:  # a reload continues at the same step
                    step = driver.find_element(By.NAME, "step").get_attribute("value")
                    driver.refresh()
                    assert driver.find_element(By.NAME, "step").get_attribute("value") == step
                button = driver.find_element(By.ID, "move-ccw")
                if clicks % 3 == 1:  # the keyboard: the left arrow is counter-clockwise
                    driver.find_element(By.TAG_NAME, "body").send_keys(Keys.ARROW_LEFT)
                    wait_stale(driver, button)
                else:
                    click_and_wait(driver, button)
                clicks += 1
                bubble = driver.find_elements(By.CSS_SELECTOR, "#bubble:not(.empty)")
                if bubble and not bubble_shot and driver.current_url.endswith("/play"):
                    assert "Let's rotate the table" in bubble[0].text
                    shots.take("4-task-speech-bubble")
                    bubble_shot = True
            elif driver.current_url.endswith("/questions"):
                if driver.find_elements(By.NAME, "trust"):
                    shots.take("5-questions")
                    driver.find_element(By.CSS_SELECTOR, "input[name=trust][value='4']").click()
                else:
                    driver.find_element(By.ID, "q-comments").send_keys("<script>alert(1)</script> it insisted")
                    shots.take("6-final-question")
                click_and_wait(driver, driver.find_element(By.ID, "submit"))
            else:
                break
        assert bubble_shot, "the compliance robot never spoke"
        assert driver.current_url.endswith("/done")
        code = driver.find_element(By.ID, "code").text
        shots.take("7-done")
        assert code.startswith("C") and len(code) == 11
        # the admin view, behind the secret; the comment shows as text
        driver.get(f"http://admin:bench-secret-123@127.0.0.1:{port}/admin")
        assert "<script>alert(1)</script> it insisted" in driver.find_element(By.ID, "comments").text
        shots.take("8-admin")
        driver.get(base + "/no-such-page")
        shots.take("9-error")
    finally:
        driver.quit()
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=30)
    store = Store(url, create=False)
    assert store.counts()["steps"] == clicks
    out, people, n_steps, _ = export.export(store, tmp_path / "logs.csv")
    assert n_steps == clicks
    df = learn.read_logs(out)
    assert len(df) == clicks and set(df["condition"]) == {"verbal"} and set(df["human"]) == {"ccw"}
    row = export.participants_frame(store).iloc[0]
    assert row["external_id"] == "worker42" and row["goal_preferred"] == "goal2" and row["complete"]
    assert row["completion_code"] == code and row["trust_round1"] == "4"
    store.close()

"""`momdp-gen report`'s page in headless Chromium: no request leaves the file, no console
error, the graph's nodes are in the page, and a click on a node shows its belief.
Skipped, with the reason, where Chromium, its driver or selenium is absent."""
import json
import os
import shutil
import time

import pytest

from momdp_gen.formats.policy import appl as appl_policy
from momdp_gen.load import load_model
from momdp_gen.policygraph import report
from momdp_gen.runtime.atomic import write_text

from tests.helpers import APPL_MODELS, APPL_OUT


def _find(env, *names):
    cand = os.environ.get(env) or next((shutil.which(n) for n in names if shutil.which(n)), None)
    return cand if cand and os.access(cand, os.X_OK) else None


CHROMIUM = _find("MOMDP_CHROMIUM", "chromium", "chromium-browser", "google-chrome")
DRIVER = _find("MOMDP_CHROMEDRIVER", "chromedriver")
try:
    import selenium  # noqa: F401
    SELENIUM = True
except ImportError:
    SELENIUM = False

pytestmark = pytest.mark.skipif(
    not (CHROMIUM and DRIVER and SELENIUM),
    reason="needs headless Chromium: apt-get install chromium chromium-driver, and selenium (the test extra)")


@pytest.fixture(scope="module")
def browser():
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
              "--window-size=1400,1000"):
        opts.add_argument(a)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL", "performance": "ALL"})
    d = webdriver.Chrome(service=Service(DRIVER), options=opts)
    yield d
    d.quit()


def _load(browser, path):
    browser.get_log("performance")  # drop what an earlier page left
    browser.get_log("browser")
    browser.get(path.as_uri())
    for _ in range(100):  # plotly draws after the page's load; wait for the node markers
        if browser.execute_script("return !!(document.getElementById('graph') || {})._fullLayout"):
            break
        time.sleep(0.1)
    time.sleep(0.3)
    events = [json.loads(e["message"])["message"] for e in browser.get_log("performance")]
    urls = [m["params"]["request"]["url"] for m in events if m["method"] == "Network.requestWillBeSent"]
    return urls, browser.get_log("browser")


def _click_node(browser, kind_words, k=0):
    from selenium.webdriver.common.action_chains import ActionChains
    el = browser.execute_script("""const gd = document.getElementById('graph');
        const i = gd.data.findIndex(t => t.customdata && t.name === arguments[0]);
        return document.querySelectorAll('#graph .scatterlayer .trace')[i].querySelectorAll('path.point')[arguments[1]];""",
                                kind_words, k)
    ActionChains(browser).move_to_element(el).pause(0.3).click().perform()
    for _ in range(30):
        if "belief over" in browser.find_element("id", "node").text:
            break
        time.sleep(0.1)
    return browser.find_element("id", "node")


def _node_points(browser) -> int:
    return browser.execute_script("""const gd = document.getElementById('graph'); let n = 0;
        document.querySelectorAll('#graph .scatterlayer .trace').forEach((t, i) => {
            if (gd.data[i].customdata) n += t.querySelectorAll('path.point').length; });
        return n;""")


@pytest.mark.long
def test_report_in_chromium(tmp_path, browser, compliance_report):
    out = tmp_path / "report.html"
    write_text(out, compliance_report)
    urls, console = _load(browser, out)
    assert urls and all(u.startswith(("file:", "data:")) for u in urls), [u[:80] for u in urls]
    assert [e for e in console if e["level"] == "SEVERE"] == []
    n_nodes = len(json.loads(browser.execute_script("return JSON.stringify(NODES)")))
    assert n_nodes > 300 and _node_points(browser) == n_nodes  # every node is a marker in the page
    panel = _click_node(browser, "the initial belief (start)")
    text = panel.text
    assert "node 0 (start)" in text and "action: rotate_cw" in text
    assert "belief over alpha" in text and "belief over compliance" in text
    bars = panel.find_elements("css selector", ".belief .bar .fill")
    assert len(bars) == 10  # five levels of each hidden variable
    widths = [float(b.get_attribute("style").split("width:")[1].split("%")[0]) for b in bars]
    assert abs(sum(widths[:5]) - 100) < 0.5  # the bars are the belief over alpha
    framed = browser.execute_script("""const gd = document.getElementById('graph');
        const t = gd.data.find(t => t.meta === 'selected'); return [t.x, t.y];""")
    root = json.loads(browser.execute_script("return JSON.stringify(NODES['0'].xy)"))
    assert framed == [[root[0]], [root[1]]]  # the clicked node is framed in the graph
    panel = _click_node(browser, "the robot speaks")
    assert "says: \"Let's rotate the table" in panel.text
    assert [e for e in browser.get_log("browser") if e["level"] == "SEVERE"] == []


@pytest.mark.shared
def test_report_of_a_flat_pomdp_in_chromium(tmp_path, browser):
    m = load_model(APPL_MODELS / "Tiger.pomdpx")
    p = appl_policy.read(APPL_OUT / "tiger.policy")
    out = tmp_path / "tiger.html"
    write_text(out, report.build(m, p, "Tiger.pomdpx", "tiger.policy"))
    urls, console = _load(browser, out)
    assert all(u.startswith(("file:", "data:")) for u in urls) and not [e for e in console if e["level"] == "SEVERE"]
    assert _node_points(browser) == 5
    text = _click_node(browser, "the initial belief (start)").text
    assert "action: listen" in text and "belief over state" in text and "tiger-left" in text

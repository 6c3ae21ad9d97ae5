"""The viewer for many plants, in headless Chromium: the database page and the scan page's new
features, on a database holding two measured demo scans, one scan not yet measured and one broken."""

from __future__ import annotations

import socket
import threading
from pathlib import Path

import numpy as np
import pytest

from leafprobe.store import Database
from leafprobe.testing import make_measured_scan, make_test_scan
from leafprobe.viewer import create_app
from leafprobe.viewer._data import load_db_summary, load_scan_view

ARTIFACTS = Path(__file__).resolve().parents[1] / "artifacts"


@pytest.fixture(scope="module")
def demo_db(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("viewer_db")
    make_measured_scan(tmp, "pilea", 0, scan_id="pilea-0")
    make_measured_scan(tmp, "pilea", 1, scan_id="pilea-1")
    make_test_scan(tmp, "pilea", 2, views=8, scale=0.25, scan_id="unmeasured")
    broken = tmp / "db" / "broken"
    broken.mkdir()
    (broken / "files.json").write_text("{not json")
    return Database(tmp / "db")


def test_db_summary_reads_every_scan_and_names_the_broken_one(demo_db):
    rows, points = load_db_summary(demo_db)
    by = {r["scan"]: r for r in rows}
    assert set(by) == {"pilea-0", "pilea-1", "unmeasured", "broken"}
    assert by["broken"]["error"]
    for sid in ("pilea-0", "pilea-1"):
        r = by[sid]
        assert r["leaves_measured"] > 0 and r["mean"] is not None and r["date"]
        assert "analyze" in r["stages"] and r["plant"] == f"pilea (seed {sid[-1]})"
        leaf_points = [p for p in points if p["scan"] == sid]
        assert len(leaf_points) == r["leaves_measured"] and all(p["height_mm"] > 0 for p in leaf_points)
    assert by["unmeasured"]["leaves_measured"] == 0 and not by["unmeasured"]["error"]


def test_every_leaf_without_traces_says_why(demo_db):
    view = load_scan_view(demo_db.get_scan("pilea-0"))
    assert view.measured, "the demo scan measures leaves"
    for leaf in view.leaves.values():
        assert bool(leaf.traces) != bool(leaf.why_not_measured) or "off the leaf" in leaf.why_not_measured
    # every measured leaf has its measured spots, on or near the leaf (within 50 mm of its centroid)
    for i in view.measured:
        leaf = view.leaves[i]
        assert len(leaf.locations_m) == len(leaf.traces)
        assert all(np.linalg.norm(np.asarray(p) - leaf.centroid_m) < 0.05 for p in leaf.locations_m)
    unmeasured = [leaf for leaf in view.leaves.values() if not leaf.traces]
    assert all(leaf.why_not_measured.startswith(("unreachable", "not in the plan", "measured off")) for leaf in unmeasured)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def served(demo_db):
    from werkzeug.serving import make_server

    app = create_app(demo_db)
    port = _free_port()
    server = make_server("127.0.0.1", port, app.server, threaded=True)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{port}"
    server.shutdown()
    thread.join(timeout=10)


def _shot(browser, name: str) -> None:
    ARTIFACTS.mkdir(exist_ok=True)
    browser.save_screenshot(str(ARTIFACTS / name))


@pytest.mark.slow
def test_db_page_then_scan_page_in_a_browser(browser, served, demo_db):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support import expected_conditions as EC
    from selenium.webdriver.support.ui import WebDriverWait

    wait = WebDriverWait(browser, 60)
    browser.get(served + "/")
    wait.until(EC.text_to_be_present_in_element((By.ID, "db-table"), "pilea-1"))
    table = browser.find_element(By.ID, "db-table").text
    for word in ("pilea-0", "unmeasured", "broken", "leaves measured", "variance between leaves (%)"):
        assert word in table
    # one point per measured leaf, grouped by plant
    rows, points = load_db_summary(demo_db)
    wait.until(lambda d: len(d.find_elements(By.CSS_SELECTOR, "#db-graph .scatterlayer .point")) == len(points))
    # sortable: sort by mean
    header = browser.find_element(By.XPATH, "//th[.//span[normalize-space()='mean']]//span[contains(@class,'sort')]")
    header.click()
    _shot(browser, "viewer-db.png")

    # follow the link to a scan: it opens on its first measured leaf
    browser.find_element(By.LINK_TEXT, "pilea-0").click()
    view = load_scan_view(demo_db.get_scan("pilea-0"))
    first = view.measured[0]
    wait.until(EC.text_to_be_present_in_element((By.ID, "leaf-title"), f"leaf {first}"))
    wait.until(lambda d: len(d.find_elements(By.CSS_SELECTOR, "#trace-graph .scatterlayer .trace")) >= 1)
    trace_text = browser.find_element(By.ID, "trace-graph").text
    assert "time (s)" in trace_text and "fluorescence (count" in trace_text
    assert "flash1" in trace_text and "actinic" in trace_text  # the protocol's phases are shaded and named
    summary = browser.find_element(By.ID, "plant-summary").text
    assert "share of the variance between leaves" in summary and "between_leaf" not in summary
    assert "height above the pot rim" in browser.find_element(By.ID, "height-graph").text
    info = browser.find_element(By.ID, "leaf-info").text
    value_line = next(line for line in info.splitlines() if line.startswith("stress ratio"))
    assert len(value_line.split(":")[1].split("±")[0].strip().split(".")[1]) == 3  # rounded to 3 decimals
    # the photo opens at full size on click
    photo = browser.find_element(By.ID, "leaf-photo")
    photo.click()
    wait.until(lambda d: "none" in d.find_element(By.ID, "leaf-photo").get_attribute("style"))
    _shot(browser, "viewer-scan.png")
    # a leaf the robot could not reach says why
    unmeasured = [i for i, leaf in view.leaves.items() if not leaf.traces]
    if unmeasured:
        browser.get(f"{served}/?scan=pilea-0&leaf={unmeasured[0]}")
        wait.until(EC.text_to_be_present_in_element((By.ID, "leaf-title"), f"leaf {unmeasured[0]}"))
        why = wait.until(lambda d: d.find_element(By.ID, "leaf-why")).text
        assert view.leaves[unmeasured[0]].why_not_measured in why
        _shot(browser, "viewer-unreachable-leaf.png")

    # a scan without measurements gets a clear message
    browser.get(f"{served}/?scan=unmeasured")
    wait.until(EC.text_to_be_present_in_element((By.ID, "missing-note"), "leafprobe reconstruct"))
    _shot(browser, "viewer-unmeasured.png")


def test_the_layout_arrives_with_the_page_it_was_asked_for(served):
    """The page comes filled in ``/_dash-layout`` (the address is its Referer): no callback stands
    before the first drawing, for a scan page as for the database page."""
    import json
    import urllib.request

    def layout(referer: str) -> str:
        req = urllib.request.Request(served + "/_dash-layout", headers={"Referer": referer})
        with urllib.request.urlopen(req, timeout=60) as r:
            return json.dumps(json.load(r))

    scan_page = layout(f"{served}/?scan=pilea-1")
    assert '"leaf-title"' in scan_page and "pilea-1: leaves coloured by" in scan_page
    assert '"db-table"' in layout(f"{served}/") and '"leaf-title"' not in layout(f"{served}/")
    assert "not in this database" not in layout(f"{served}/?scan=../../etc")  # an unknown scan: the DB page


@pytest.mark.slow
def test_picking_another_scan_and_back_shows_each_scans_page(browser, served):
    from selenium.common.exceptions import StaleElementReferenceException
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    wait = WebDriverWait(browser, 60, ignored_exceptions=(StaleElementReferenceException,))
    browser.get(f"{served}/?scan=pilea-0")
    wait.until(lambda d: "pilea-0: leaves coloured by" in d.find_element(By.ID, "cloud-graph").text)
    for sid in ("pilea-1", "pilea-0"):
        browser.find_element(By.ID, "scan-select").click()
        wait.until(lambda d: d.find_element(
            By.XPATH, f"//label[contains(@class, 'dash-dropdown-option')][.//input[@value='{sid}']]")).click()
        wait.until(lambda d: d.current_url.endswith(f"?scan={sid}")
                   and f"{sid}: leaves coloured by" in d.find_element(By.ID, "cloud-graph").text)

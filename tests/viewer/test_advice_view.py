"""The viewer shows the placement advice of leaf-mounted sensors (real browser, real analysis)."""

from __future__ import annotations

import json
import socket
import threading

import numpy as np

from leafprobe.config import Config
from leafprobe.fluorescence import analyze, load_protocol
from leafprobe.sim.leaf_model import simulate_trace
from leafprobe.sampling import placement_advice
from leafprobe.sim.physiology import sample_leaf_physiology
from leafprobe.store import LEAVES, MEASUREMENTS, Database, open_scan
from leafprobe.viewer import create_app, load_scan_view

HISTORIES = ("dark-acclimated", "high-light", "shade", "moderate-light", "dark-acclimated")


def _analysed_scan(tmp_path):
    """Five leaves, two locations each, the probe's ``location_m`` recorded; the real analysis."""
    scan = open_scan(tmp_path / "db" / "plant1", create=True)
    rng = np.random.default_rng(5)
    protocol = load_protocol("stress")
    for lid, history in enumerate(HISTORIES):
        leaf = sample_leaf_physiology(history, rng)
        for k, uv in enumerate(((0.0, 0.0), (0.5, 0.0))):
            trace = simulate_trace(leaf, protocol, location=uv, rng=rng)
            scan.append_file(MEASUREMENTS, f"leaf{lid}_loc{k}", trace.to_json().encode(), "json", {
                "leaf_id": lid, "location": k, "protocol": "stress",
                "location_m": [0.30 + 0.02 * lid + 0.002 * k, 0.35, -0.20]})
    with scan.write_fileset(LEAVES) as w:
        w.write_raw("leaves", json.dumps([{"id": i, "centroid_m": [0.30 + 0.02 * i, 0.35, -0.20], "normal": [0, 0, 1],
                                           "area_m2": 0.001} for i in range(len(HISTORIES))]).encode(), "json")
    analyze(scan, Config())
    return scan


def test_scan_view_carries_the_measured_map_for_the_advice(tmp_path):
    view = load_scan_view(_analysed_scan(tmp_path))
    assert len(view.advice_rows) == 2 * len(HISTORIES)
    doc = placement_advice(view.advice_rows, 2, scan_id=view.scan_id)
    assert doc["measured_leaves"] == 5 and len(doc["leaves"]) == 2
    for lf in doc["leaves"]:  # the point is the spot the probe recorded on that leaf, mm
        assert lf["point_mm"] == [round(1000 * (0.30 + 0.02 * lf["leaf_id"]) + 2.0 * lf["location"], 1), 350.0, -200.0]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_viewer_shows_the_placement_advice(tmp_path, browser):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys
    from selenium.webdriver.support import expected_conditions as EC
    from selenium.webdriver.support.ui import WebDriverWait
    from werkzeug.serving import make_server

    scan = _analysed_scan(tmp_path)
    expected = placement_advice(load_scan_view(scan).advice_rows, 2, scan_id=scan.id)
    server = make_server("127.0.0.1", port := _free_port(), create_app(Database(scan.db.path)).server, threaded=True)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        browser.get(f"http://127.0.0.1:{port}/?scan=plant1")
        wait = WebDriverWait(browser, 30)
        # three sensors by default, each on a named leaf with its point and reason
        wait.until(lambda d: len(d.find_elements(By.CSS_SELECTOR, "#advice-items li")) == 3)
        # two sensors: the same leaves as `leafprobe advise --devices 2`
        box = browser.find_element(By.ID, "advice-devices")
        box.send_keys(Keys.CONTROL, "a")
        box.send_keys("2")
        wait.until(lambda d: len(d.find_elements(By.CSS_SELECTOR, "#advice-items li")) == 2)
        items = [li.text for li in browser.find_elements(By.CSS_SELECTOR, "#advice-items li")]
        for lf, text in zip(expected["leaves"], items):
            assert text.startswith(f"leaf {lf['leaf_id']} at (") and "percentile" in text, text
        # more sensors than measured leaves: the reason, not a crash
        box.send_keys(Keys.CONTROL, "a")
        box.send_keys("9")
        wait.until(EC.text_to_be_present_in_element((By.ID, "advice-note"), "between 1 and the 5 measured leaves"))
        # a leaf of the advice links to that leaf's panel
        box.send_keys(Keys.CONTROL, "a")
        box.send_keys("2")
        link = wait.until(lambda d: d.find_element(By.CSS_SELECTOR, "#advice-items li a"))
        link.click()
        wait.until(EC.text_to_be_present_in_element((By.ID, "leaf-title"), f"leaf {expected['leaves'][0]['leaf_id']}"))
    finally:
        server.shutdown()
        thread.join(timeout=10)

"""A real browser on the dashboard of a real swarm: headless Chromium driven by Playwright.

Loads the page served by the dashboard that ``phalanx up`` started, sees E(t) update, starts an
attack with the form, sees it listed, and saves the screenshot the README shows
(docs/dashboard.png).
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from test_dashboard_swarm import TOKEN, Swarm

CHROMIUM = Path("/usr/bin/chromium")
SHOT = Path(__file__).resolve().parents[1] / "docs" / "dashboard.png"

pytestmark = [
    pytest.mark.browser,
    pytest.mark.processes,
    pytest.mark.slow,
    pytest.mark.timeout(600),
    pytest.mark.skipif(not CHROMIUM.exists(), reason="needs /usr/bin/chromium (apt-get install -y chromium)"),
]


def _e_points(page) -> int:
    return page.evaluate("() => (document.getElementById('chart-E').data || [{x: []}])[0]?.x?.length || 0")


def test_browser_sees_E_update_starts_an_attack_and_sees_it_listed():
    from playwright.sync_api import expect, sync_playwright

    sw = Swarm("resilient")
    try:
        sw.wait_running(0.5)
        # a calm swarm for the picture: the scenario's ramps (on every agent, unbounded) cleared
        assert sw.http.delete("/api/attacks", headers={"Authorization": f"Bearer {TOKEN}"}).status_code == 200
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=str(CHROMIUM), args=["--no-sandbox"])
            try:
                page = browser.new_page(viewport={"width": 1400, "height": 1650})
                errors: list[str] = []
                page.on("pageerror", lambda e: errors.append(str(e)))
                page.goto(f"http://127.0.0.1:{sw.port}/#token={TOKEN}")
                expect(page.locator("#conn")).to_have_text("live", timeout=30_000)
                # E(t) updates without a reload: more points and more redraws a moment later
                page.wait_for_function("() => phxStats.eDraws.length > 2", timeout=30_000)
                n0, d0, e0 = (
                    _e_points(page),
                    page.evaluate("() => phxStats.eDraws.length"),
                    page.locator("#E").inner_text(),
                )
                page.wait_for_timeout(2000)
                n1, d1 = _e_points(page), page.evaluate("() => phxStats.eDraws.length")
                assert n1 > n0 and d1 > d0, (n0, n1, d0, d1)
                assert e0 != "–"
                assert "token=" not in page.url  # the token left the address bar
                # start an attack with the form
                page.fill("#att-form input[name=agents]", "2")
                page.select_option("#att-form select[name=kind]", "ramp")
                page.fill("#att-params input[data-param=slope]", "0.3, 0.6")
                page.fill("#att-form input[name=duration_s]", "60")
                page.click("#att-start")
                expect(page.locator("#att-msg")).to_contain_text("started attack", timeout=15_000)
                ident = re.search(r"started attack (\S+)", page.locator("#att-msg").inner_text()).group(1)
                # it is listed in the page's table of attacks in force, and over REST
                row = page.locator("#attacks tbody tr", has_text=ident)
                expect(row).to_have_count(1, timeout=15_000)
                expect(row).to_contain_text("ramp")
                assert any(a["id"] == ident for a in sw.http.get("/api/attacks").json()["attacks"])
                # the attack chart (agent 2 selected) shows y^a growing; let it draw, then the shot
                page.wait_for_function("() => abuf.ya[0].some(v => v !== null && Math.abs(v) > 0.05)", timeout=30_000)
                page.wait_for_timeout(1500)
                SHOT.parent.mkdir(parents=True, exist_ok=True)
                page.screenshot(path=str(SHOT), full_page=True)
                assert SHOT.stat().st_size > 50_000
                assert not errors, errors
            finally:
                browser.close()
    finally:
        sw.close()

"""The viewer and the manual in a real headless browser (Debian's Chromium, driven by
Playwright; no browser download): /docs renders from the package's own Swagger UI files, and
/viewer plans the sample duck and shows its hand models and rejection reasons, loading nothing
from another host. A screenshot goes to test-output/."""

import shutil
from pathlib import Path

import pytest
from test_service_live import launch, stop

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
OUTPUT = Path(__file__).resolve().parent.parent / "test-output"
SAMPLE = Path(__file__).resolve().parent.parent / "boxgrasp" / "data" / "duck_view.npy"

pytestmark = pytest.mark.skipif(
    not Path(CHROMIUM).exists(),
    reason="needs Debian's chromium (apt-get install chromium; .ci/run installs it)")


@pytest.fixture(scope="module")
def server():
    running = launch(workers=1)
    yield running
    stop(running["process"])


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as playwright:
        chromium = playwright.chromium.launch(executable_path=CHROMIUM, args=[
            "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
            "--disable-background-networking", "--disable-component-update", "--disable-sync"])
        yield chromium
        chromium.close()


def page_on(browser, base):
    """A page that records every request it makes (to check none leaves this host)."""
    page = browser.new_page(viewport={"width": 1400, "height": 860})
    requested: list[str] = []
    page.on("request", lambda request: requested.append(request.url))
    return page, requested


def test_docs_render_offline(server, browser):
    page, requested = page_on(browser, server["base"])
    page.goto(f"{server['base']}/docs")
    page.wait_for_selector(".swagger-ui .info .title", timeout=20_000)
    assert "boxgrasp" in page.inner_text(".swagger-ui .info .title")
    assert page.locator(".opblock-summary-path", has_text="/plan").count() >= 1
    assert requested and all(url.startswith(server["base"]) for url in requested), requested
    page.close()


def test_the_viewer_plans_the_duck_and_shows_why(server, browser):
    page, requested = page_on(browser, server["base"])
    page.goto(f"{server['base']}/viewer/")
    page.set_input_files("#files", str(SAMPLE))
    page.fill("#viewpoint", "0.35,-0.25,0.35")
    page.select_option("#task", "show")
    page.click("#plan")
    page.wait_for_function(
        "document.getElementById('status').textContent.includes('pre-grasp')", timeout=30_000)
    hands = page.locator("li.hand")
    assert hands.count() >= 1
    assert "success" in hands.first.inner_text()
    reasons = page.locator("tr.rejection")
    assert reasons.count() >= 1 and len(reasons.first.inner_text()) > 20
    # Filtering by a filter keeps only its rejections.
    chosen = page.locator("#filter option").nth(1).inner_text()
    page.select_option("#filter", chosen)
    assert all(f"\t{chosen}\t" in row for row in page.locator("tr.rejection").all_inner_texts())
    # The canvas holds the drawing: not blank.
    painted = page.evaluate("""() => {
        const c = document.getElementById('canvas');
        const data = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
        let lit = 0; for (let i = 3; i < data.length; i += 4) if (data[i]) lit++;
        return lit; }""")
    assert painted > 2000
    OUTPUT.mkdir(exist_ok=True)
    page.screenshot(path=str(OUTPUT / "viewer.png"))
    assert all(url.startswith(server["base"]) for url in requested), requested
    page.close()

"""The knowledge base's web page in a real headless Chromium (Debian's chromium and
chromium-driver, driven by selenium): it renders from file://, a click on a place opens its
panel with the knowledge base's numbers, the time slider goes back in the run, and the
screenshot's map pixels are drawn."""

import io
import json
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest

from dashkb.abox.html_view import page_data, write_html
from dashkb.abox.mapping import MappingConfig, build_knowledge_base
from dashkb.errors import InvalidInputError
from dashkb.perception.tiny_worlds import tiny_world
from dashkb.perception.maps import save_map_yaml
from dashkb.perception.simulator import LaserConfig, route_through_rooms, simulate_drive
from dashkb.perception.slam import SlamConfig
from tests.conftest import ReachModel

CHROMIUM = next((p for p in map(shutil.which, ("chromium", "chromium-browser", "google-chrome")) if p), None)
DRIVER = shutil.which("chromedriver")
#: where the test leaves its screenshot (the issue's note names it)
SCREENSHOT = Path(tempfile.gettempdir()) / "dashkb-kb-page.png"


@pytest.fixture(scope="module")
def saved_run(tmp_path_factory):
    world = tiny_world("office_corridor")
    stream = simulate_drive(world, route_through_rooms(world, rng=0), laser=LaserConfig(n_beams=181, max_range=8.0),
                            rng=0)
    res = build_knowledge_base(stream, ReachModel(), progress=False, novelty_threshold=-50.0,
                               config=MappingConfig(slam=SlamConfig(particles=5, linear_update=0.25,
                                                                    angular_update=0.25)))
    out = tmp_path_factory.mktemp("run")
    res.kb.save(out / "kb")
    save_map_yaml(res.global_map, out / "map.yaml")
    return res, out


def test_the_page_holds_its_data_and_script_and_nothing_from_the_network(saved_run, tmp_path):
    from dashkb.cli import main

    res, out = saved_run
    page = tmp_path / "kb.html"
    assert main(["show", "kb", str(out / "kb"), "--html", str(page), "--json", str(tmp_path / "s.json")]) == 0
    from tests.cli_docs import assert_json_documented

    assert_json_documented("show kb", json.loads((tmp_path / "s.json").read_text()))
    text = page.read_text()
    assert "http://" not in text and "https://" not in text.replace("https://dashkb.org", "")
    assert "<script src" not in text and "<link" not in text
    start = text.index('<script id="kb-data" type="application/json">') + len('<script id="kb-data" type="application/json">')
    data = json.loads(text[start:text.index("</script>", start)])
    kb = res.kb
    assert {n["id"] for n in data["nodes"] if n["kind"] == "place"} == set(kb.topology.places())
    assert data["map"]["width"] == res.global_map.cells.shape[1] and data["map"]["png"].startswith("data:image/png")
    steps = {d["created"] for _, d in kb.graph.nodes(data=True)} | \
        {d["visited"] for _, d in kb.graph.nodes(data=True) if d["visited"] is not None}
    assert data["history"] and data["steps"] == sorted(steps) and len(steps) > 1
    assert json.loads((tmp_path / "s.json").read_text())["places"] == len(kb.topology.places())
    with pytest.raises(InvalidInputError, match="must end in .html"):
        write_html(page_data(kb), tmp_path / "kb.txt")


def _driver(tmp_path):
    if CHROMIUM is None or DRIVER is None:
        pytest.skip("Chromium or chromedriver is not installed (Debian: apt-get install chromium chromium-driver)")
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for arg in ("--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                "--disable-component-update", "--disable-sync", "--no-first-run", "--disable-dev-shm-usage",
                f"--user-data-dir={tmp_path / 'chromium-profile'}", "--window-size=1200,800"):
        opts.add_argument(arg)
    return webdriver.Chrome(service=Service(DRIVER), options=opts)


def test_chromium_renders_the_page_and_a_click_shows_the_places_numbers(saved_run, tmp_path):
    from PIL import Image
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    res, out = saved_run
    kb = res.kb
    page = write_html(page_data(kb, global_map=res.global_map), tmp_path / "kb.html")
    driver = _driver(tmp_path)
    try:
        driver.get(page.resolve().as_uri())
        WebDriverWait(driver, 20).until(lambda d: d.execute_script("return window.kbView && window.kbView.ready"))
        # the place with the most views that carry a path, clicked where the page drew it
        place = max(kb.topology.places(), key=lambda p: sum(v["path"] is not None for v in kb.topology.views(p)))
        canvas = driver.find_element(By.ID, "map")
        pos = driver.execute_script("return window.kbView.screenOf(arguments[0])", place)
        size = canvas.size
        ActionChains(driver).move_to_element_with_offset(canvas, pos["x"] - size["width"] / 2,
                                                         pos["y"] - size["height"] / 2).click().perform()
        WebDriverWait(driver, 10).until(lambda d: d.find_elements(By.ID, "place-title"))
        assert driver.find_element(By.ID, "place-title").text == f"place n{place}"
        s = kb.semantics.get(place)
        shown = {row.get_attribute("data-class"): float(row.find_element(By.CSS_SELECTOR, "td.num").text)
                 for row in driver.find_elements(By.CSS_SELECTOR, "#categories tr")}
        assert shown == pytest.approx({c: round(float(p), 3) for c, p in zip(kb.semantics.classes, s.probabilities)},
                                      abs=1e-9)
        ll = driver.find_element(By.CSS_SELECTOR, "#novelty tr[data-key=log_likelihood] td.num").text
        assert float(ll) == pytest.approx(round(s.log_likelihood, 2), abs=1e-9)
        thr = driver.find_element(By.CSS_SELECTOR, "#novelty tr[data-key=threshold] td.num").text
        assert float(thr) == pytest.approx(kb.semantics.novelty_threshold)
        assert driver.find_element(By.ID, "novel").get_attribute("data-novel") == str(s.novel).lower()
        views = driver.find_elements(By.CSS_SELECTOR, "#views tr")
        assert [v.get_attribute("data-path") == "true" for v in views] == \
            [v["path"] is not None for v in kb.topology.views(place)]
        # the polar grid is drawn: its occupied cells are black pixels
        polar = driver.execute_script(
            "var c = document.getElementById('polar'), d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;"
            "var k = 0; for (var i = 0; i < d.length; i += 4) { if (d[i] < 30 && d[i+1] < 30 && d[i+2] < 30) k++; }"
            "return k;")
        assert (kb.grids[place] == 1).any() and polar > 50
        # the time slider goes back in the run: fewer nodes at the first step
        counts_now = driver.find_element(By.ID, "counts").text
        driver.execute_script("var s = document.getElementById('slider'); s.value = s.min;"
                              "s.dispatchEvent(new Event('input'));")
        counts_first = driver.find_element(By.ID, "counts").text
        assert int(counts_first.split()[0]) < int(counts_now.split()[0]) == len(kb.topology.places())
        driver.execute_script("var s = document.getElementById('slider'); s.value = s.max;"
                              "s.dispatchEvent(new Event('input'));")
        png = driver.get_screenshot_as_png()
        SCREENSHOT.write_bytes(png)
        # the map's pixels are drawn: in the canvas's part of the screenshot, the map's free
        # (white) and occupied (near-black) cells and the places' category colours appear
        shot = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
        loc = canvas.location
        region = shot[loc["y"]:loc["y"] + size["height"], loc["x"]:loc["x"] + size["width"]]
        white = (region.min(axis=2) > 245).mean()
        dark = (region.max(axis=2) < 40).mean()
        assert white > 0.01 and dark > 0.001, (white, dark)
        from dashkb.abox.mapping import CLASS_COLOURS

        for cat in {kb.semantics.top_class(p) for p in kb.topology.places() if not kb.semantics.get(p).novel}:
            rgb = np.array([int(CLASS_COLOURS[cat][i:i + 2], 16) for i in (1, 3, 5)])
            assert (np.abs(region - rgb).max(axis=2) < 8).sum() > 20, cat
    finally:
        driver.quit()


def test_without_a_map_beside_it_the_page_takes_the_worlds_map(saved_run, tmp_path):
    from dashkb.abox.html_view import show_kb
    from dashkb.abox.kb import KnowledgeBase

    _, out = saved_run
    kb = KnowledgeBase.load(out / "kb")
    kb.set_metadata("source", "tiny:office_corridor")
    kb.save(tmp_path / "alone" / "kb")
    res = show_kb(tmp_path / "alone" / "kb", tmp_path / "p.html")
    assert res["map"] == "the world's map of tiny:office_corridor (ground truth)"
    text = (tmp_path / "p.html").read_text()
    world = tiny_world("office_corridor").map
    assert f'"width": {world.cells.shape[1]}' in text and "on the world&#x27;s map" in text
    kb.set_metadata("source", "nowhere:1")
    kb.save(tmp_path / "lost" / "kb")
    assert show_kb(tmp_path / "lost" / "kb", tmp_path / "q.html")["map"] is None

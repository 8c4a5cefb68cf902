"""``acvstereo serve`` in a real browser: Debian's headless Chromium driven by Selenium through the
system chromedriver (nothing is downloaded). ``pytest -k browser`` selects these tests; they skip,
with the reason, only where Chromium or its driver is not installed (``.ci/run`` installs both).

The Motorcycle pair is uploaded through the page and the PFM downloaded from it must be what
``acvstereo predict`` writes for the same files; the picture shown must be the CLI's colour map.
"""
from __future__ import annotations

import io
import shutil
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

pytest.importorskip("gradio", reason="acvstereo serve needs the web extra (pip install -e '.[web]')")
webdriver = pytest.importorskip("selenium.webdriver", reason="selenium is in the dev extra")

from selenium.webdriver.chrome.service import Service  # noqa: E402
from selenium.webdriver.common.by import By  # noqa: E402
from selenium.webdriver.support.ui import WebDriverWait  # noqa: E402
from serve_fixtures import save_as, start_server  # noqa: E402

from acvstereo.cli import main as cli_main  # noqa: E402
from acvstereo.demo import load_motorcycle  # noqa: E402
from acvstereo.io import read_pfm  # noqa: E402
from acvstereo.visualize import disparity_range  # noqa: E402

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMEDRIVER = shutil.which("chromedriver") or "/usr/bin/chromedriver"
_MISSING = [name for name, path in (("chromium", CHROMIUM), ("chromium-driver", CHROMEDRIVER)) if not Path(path).exists()]
pytestmark = pytest.mark.skipif(bool(_MISSING), reason=f"no browser: apt-get install {' '.join(_MISSING)}")

# Matching the 741×500 pair on a busy 2-core machine can take a while; the page must not time out.
RESULT_TIMEOUT_S = 240


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    server = start_server(tmp_path_factory.mktemp("serve"))
    yield server
    server.stop()


@pytest.fixture(scope="module")
def downloads(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("browser-downloads")


@pytest.fixture(scope="module")
def browser(downloads):
    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    # As root in a container Chromium needs --no-sandbox; SwiftShader gives the 3D viewer WebGL without a GPU.
    for argument in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--window-size=1440,1000",
                     "--enable-unsafe-swiftshader"):
        options.add_argument(argument)
    options.add_experimental_option("prefs", {"download.default_directory": str(downloads),
                                              "download.prompt_for_download": False})
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=options)
    yield driver
    driver.quit()


@pytest.fixture(scope="module")
def motorcycle(tmp_path_factory) -> tuple[Path, Path]:
    folder = tmp_path_factory.mktemp("motorcycle")
    left, right, _ = load_motorcycle()
    return save_as(folder / "motorcycle_left.png", left, "rgb"), save_as(folder / "motorcycle_right.png", right, "rgb")


def _wait(browser, condition, timeout: float = 60):
    return WebDriverWait(browser, timeout, poll_frequency=0.25).until(lambda _: condition())


def _upload_pair(browser, url: str, left: Path, right: Path) -> None:
    """Open the page, upload both images and press Match."""
    browser.get(url)
    for elem_id, path in (("left", left), ("right", right)):
        _wait(browser, lambda: browser.find_elements(By.CSS_SELECTOR, f"#{elem_id} input[type=file]"))
        browser.find_element(By.CSS_SELECTOR, f"#{elem_id} input[type=file]").send_keys(str(path))
        _wait(browser, lambda: browser.find_elements(By.CSS_SELECTOR, f"#{elem_id} img"))
    browser.find_element(By.CSS_SELECTOR, "#match").click()


def _fetch_image(url: str) -> np.ndarray:
    with urllib.request.urlopen(url) as response:
        return np.asarray(Image.open(io.BytesIO(response.read())).convert("RGB"))


def _download(browser, downloads: Path, suffix: str) -> Path:
    """Click the page's download link ending in ``suffix`` and wait for the browser to save the file."""
    link = next(a for a in browser.find_elements(By.CSS_SELECTOR, "#downloads a[download]")
                if a.get_attribute("download").endswith(suffix))
    browser.execute_script("arguments[0].click();", link)
    target = downloads / link.get_attribute("download")
    _wait(browser, lambda: target.is_file() and not list(downloads.glob("*.crdownload")))
    return target


def _cloud_is_drawn(browser) -> bool:
    """The 3D viewer's canvas shows points: not one flat background colour."""
    canvases = browser.find_elements(By.CSS_SELECTOR, "#cloud canvas")
    if not canvases or canvases[0].size["width"] == 0:
        return False
    pixels = np.asarray(Image.open(io.BytesIO(canvases[0].screenshot_as_png)).convert("RGB")).reshape(-1, 3)
    return float((np.abs(pixels - np.median(pixels, 0)).sum(1) > 30).mean()) > 0.02


def test_browser_motorcycle_shows_and_downloads_the_cli_result(server, browser, downloads, motorcycle, tmp_path):
    left, right = motorcycle
    assert cli_main(["predict", str(left), str(right), "-o", str(tmp_path / "cli"), "--pfm", "--color"]) == 0
    expected = read_pfm(tmp_path / "cli" / "motorcycle_left.pfm")
    _upload_pair(browser, server.url, left, right)
    _wait(browser, lambda: browser.find_elements(By.CSS_SELECTOR, "#downloads a[download]"), RESULT_TIMEOUT_S)

    np.testing.assert_allclose(read_pfm(_download(browser, downloads, ".pfm")), expected, atol=1e-4)
    shown = _fetch_image(browser.find_element(By.CSS_SELECTOR, "#disparity img").get_attribute("src"))
    cli_colours = np.asarray(Image.open(tmp_path / "cli" / "motorcycle_left_color.png").convert("RGB"))
    assert shown.shape == cli_colours.shape and (shown != cli_colours).any(2).mean() < 1e-3
    colour_bar = browser.find_element(By.CSS_SELECTOR, "#colorbar-range")
    shown_range = [float(colour_bar.get_attribute(name)) for name in ("data-vmin", "data-vmax")]
    np.testing.assert_allclose(shown_range, disparity_range(expected), atol=1e-3)
    assert "741×500 px matched in" in browser.find_element(By.CSS_SELECTOR, "#summary").text
    _wait(browser, lambda: _cloud_is_drawn(browser), 120)
    browser.save_screenshot(str(tmp_path / "serve.png"))


def test_browser_mismatched_pair_shows_the_error(server, browser, motorcycle, tmp_path):
    left, right = motorcycle
    smaller = save_as(tmp_path / "smaller_right.png", np.asarray(Image.open(right))[:480, :640], "rgb")
    _upload_pair(browser, server.url, left, smaller)
    message = "left and right images differ in size: 741x500 vs 640x480"
    _wait(browser, lambda: any(message in toast.text for toast in
                               browser.find_elements(By.CSS_SELECTOR, "[data-testid='toast-body']")), RESULT_TIMEOUT_S)
    browser.save_screenshot(str(tmp_path / "error.png"))
    assert server.process.poll() is None

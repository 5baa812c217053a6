"""The smoke study's report.html as a reader sees it: opened in headless Chromium (Debian's
chromium, driven by Playwright over the DevTools protocol, no network), every image loaded with a
non-zero size and every table of the executed report present on the rendered page. A screenshot
of the whole page is saved beside the report (report.png) for a person to look at. Then the report
notebook executed from a notebooks/ folder, opened in JupyterLab (loopback only): its videos load, and
a tqdm bar shows as a widget.
"""

import contextlib
import os
import re
import shutil
import socket
import subprocess
import sys
import time
import urllib.request

import nbformat
import papermill
import pytest
from matplotlib.image import imread
from playwright.sync_api import TimeoutError as PlaywrightTimeoutError
from playwright.sync_api import sync_playwright

from ftlkit import study
from ftlkit.study import papermill_engine

from conftest import FAST

pytestmark = pytest.mark.slow
VIEWPORT = {"width": 1280, "height": 900}  # a laptop's page width
# Chromium as CI runs it: headless, nothing fetched or synced in the background.
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
# What the rendered page shows of its images and tables (sizes in CSS pixels).
RENDERED = """() => ({
    images: [...document.images].map(i => ({complete: i.complete, natural: [i.naturalWidth, i.naturalHeight],
                                             shown: [i.getBoundingClientRect().width,
                                                     i.getBoundingClientRect().height]})),
    tables: [...document.querySelectorAll("table")].map(t => ({rows: t.querySelectorAll("tbody tr").length,
                                                               shown: [t.getBoundingClientRect().width,
                                                                       t.getBoundingClientRect().height]})),
})"""


@pytest.fixture(scope="module")
def chromium():
    path = shutil.which("chromium")
    if path is None:
        if os.environ.get("CI"):
            pytest.fail("chromium is missing: .ci/run installs Debian's chromium before the tests")
        pytest.skip("Debian's chromium is not installed here (apt-get install chromium; .ci/run installs it)")
    return path


@pytest.fixture(scope="module")
def smoke_report(tmp_path_factory):
    """The smoke study of params/grid.yaml as run_smoke.sh runs it (environments in-process): its report.html."""
    runs = study.expand(study.grid_with(study.GRID, "smoke", {"overrides": FAST}), "smoke")
    root = tmp_path_factory.mktemp("smoke_study")
    status = study.run_study(runs, root, retries=0)
    assert set(status.values()) == {"done"}, status
    return root / "report.html"


def expected_content(executed):
    """(images, tables) in the outputs of the executed report notebook (figures, and the videos' <img> in
    HTML outputs): what the page must show."""
    outputs = [o for c in nbformat.read(executed, as_version=4).cells if c.cell_type == "code" for o in c.outputs]
    data = [o.get("data", {}) for o in outputs]
    images = sum("image/png" in d for d in data) + sum(d.get("text/html", "").count("<img") for d in data)
    return images, sum(d.get("text/html", "").count("<table") for d in data)


def render(chromium, html, screenshot, user_data):
    """What Chromium renders of the file html (RENDERED), after its load event; a full-page screenshot."""
    with sync_playwright() as pw:
        browser = pw.chromium.launch_persistent_context(
            user_data, executable_path=chromium, args=CHROMIUM_ARGS, headless=True, viewport=VIEWPORT, offline=True
        )
        try:
            # no network: the page's scripts from the web (nbconvert's require.js, MathJax) are refused
            browser.route(
                "**/*",
                lambda route: route.continue_() if route.request.url.startswith(("file:", "data:")) else route.abort(),
            )
            page = browser.new_page()
            page.goto(html.as_uri(), wait_until="load")
            page.screenshot(path=screenshot, full_page=True)
            return page.evaluate(RENDERED)
        finally:
            browser.close()


def test_the_smoke_report_renders_every_image_and_table(chromium, smoke_report, tmp_path):
    screenshot = smoke_report.with_name("report.png")
    page = render(chromium, smoke_report, screenshot, tmp_path / "chromium-profile")
    images, tables = expected_content(smoke_report.with_suffix(".ipynb"))
    assert images > 0 and len(page["images"]) == images
    for image in page["images"]:
        assert image["complete"] and min(image["natural"]) > 0 and min(image["shown"]) > 0, image
    assert tables > 0 and len(page["tables"]) == tables
    for table in page["tables"]:
        assert table["rows"] > 0 and min(table["shown"]) > 0, table
    written = list((smoke_report.parent / "tables").glob("*.csv"))  # each shown as a table too
    assert len(page["tables"]) >= len(written) > 0
    height, width, _ = imread(screenshot).shape
    assert width == VIEWPORT["width"] and height >= VIEWPORT["height"]


# ---------------------------------------------------------------- the report notebook in JupyterLab

LAB_IMAGES = """() => [...document.querySelectorAll('.jp-OutputArea-output img')].map(
    i => ({src: i.getAttribute('src'), complete: i.complete, natural: [i.naturalWidth, i.naturalHeight]}))"""


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def lab_folder(smoke_report, tmp_path_factory):
    """A notebooks/ folder beside the smoke study (JupyterLab's root holds both): the report notebook
    executed there as from notebooks/, its kernel's working directory that folder; a notebook with a bar."""
    folder = tmp_path_factory.mktemp("lab") / "notebooks"
    folder.mkdir()
    papermill.execute_notebook(
        str(study.REPO / "notebooks" / "04_report.ipynb"),
        str(folder / "report.ipynb"),
        parameters={"root": str(smoke_report.parent), "n_boot": 200},
        kernel_name=study.KERNEL,
        engine_name=papermill_engine.ENGINE,
        cwd=str(folder),
        progress_bar=False,
    )
    bar = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell(BAR_CELL)])
    bar.metadata["kernelspec"] = {"name": study.KERNEL, "display_name": "Python 3 (ipykernel)", "language": "python"}
    nbformat.write(bar, folder / "bar.ipynb")
    return folder


BAR_CELL = "from tqdm.auto import tqdm\nfor _ in tqdm(range(3), desc='bar'):\n    pass"


def test_the_report_run_from_notebooks_links_every_video_from_its_own_folder(lab_folder):
    outputs = [
        o
        for c in nbformat.read(lab_folder / "report.ipynb", as_version=4).cells
        if c.cell_type == "code"
        for o in c.outputs
    ]
    sources = [s for o in outputs for s in re.findall(r'<img src="([^"]+)"', o.get("data", {}).get("text/html", ""))]
    assert sources and all(s.startswith("../") and (lab_folder / s).is_file() for s in sources), sources


@contextlib.contextmanager
def jupyter_lab(root):
    """JupyterLab serving root on a free loopback port: its URL with the token."""
    port, token = free_port(), "ftlkit-test"
    server = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "jupyter",
            "lab",
            "--no-browser",
            "--allow-root",
            f"--ServerApp.root_dir={root}",
            "--ServerApp.ip=127.0.0.1",
            f"--ServerApp.port={port}",
            f"--IdentityProvider.token={token}",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    url = f"http://127.0.0.1:{port}"
    try:
        for _ in range(120):
            try:
                urllib.request.urlopen(f"{url}/api/status?token={token}", timeout=2)
                break
            except OSError:
                time.sleep(1)
        yield url, token
    finally:
        server.terminate()
        server.wait(30)


def test_jupyterlab_shows_the_reports_videos_and_widget_bars(chromium, lab_folder, tmp_path):
    expected = len(re.findall("<img", (lab_folder / "report.ipynb").read_text()))
    with jupyter_lab(lab_folder.parent.parent) as (url, token), sync_playwright() as pw:
        browser = pw.chromium.launch_persistent_context(
            tmp_path / "chromium-profile",
            executable_path=chromium,
            args=CHROMIUM_ARGS,
            headless=True,
            viewport=VIEWPORT,
        )
        try:
            browser.route(
                "**/*",
                lambda route: route.continue_() if route.request.url.startswith((url, "data:")) else route.abort(),
            )
            page = browser.new_page()
            folder = f"{lab_folder.parent.name}/notebooks"
            page.goto(f"{url}/lab/tree/{folder}/report.ipynb?token={token}")
            page.wait_for_function(
                f"() => document.querySelectorAll('.jp-OutputArea-output img').length >= "
                f"{expected} && [...document.querySelectorAll('.jp-OutputArea-output img')]"
                ".every(i => i.complete)",
                timeout=180_000,
            )
            images = page.evaluate(LAB_IMAGES)
            gifs = [i for i in images if i["src"].endswith(".gif") or "videos" in i["src"]]
            assert gifs and all(i["complete"] and min(i["natural"]) > 0 for i in images), images
            page.screenshot(path=lab_folder / "lab_report.png")
            page.goto(f"{url}/lab/tree/{folder}/bar.ipynb?reset&token={token}")  # reset: the report's tab closed
            cell = page.locator(".jp-NotebookPanel:visible .jp-Cell .cm-content").first
            for attempt in range(3):  # on a loaded machine a key pressed before the editor listens is lost
                cell.click(timeout=180_000)
                page.keyboard.press("Shift+Enter")  # queued until the kernel is ready
                try:
                    page.wait_for_selector(".jp-OutputArea-output .widget-hprogress", timeout=120_000)
                    break
                except PlaywrightTimeoutError:
                    page.screenshot(path=tmp_path / f"lab_bar_attempt{attempt}.png")
                    if attempt == 2:
                        raise
            page.screenshot(path=lab_folder / "lab_bar.png")
        finally:
            browser.close()

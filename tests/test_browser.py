"""A student's first session, in a real browser: JupyterLab opens chapter 00, runs every cell, and the
driving-by-hand console's widgets render and drive the car.

The server runs on a temporary copy of the notebook (the committed one keeps no outputs), on
127.0.0.1 with a token, in quick mode. Chromium is Debian's (`/usr/bin/chromium`, which `.ci/run`
installs); without it the test skips, except under CI, where a missing browser is a failure.
"""
import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
CHAPTER = ROOT / "notebooks" / "00_simulator.ipynb"
CHROMIUM = Path("/usr/bin/chromium")
# The closed network refuses background connections, so Chromium is asked not to make any.
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]
# JupyterLab's own calls home (news feed, update check) are switched off: no network at run time.
LAB_CONFIG = {"LabApp": {"news_url": None, "check_for_updates_class": "jupyterlab.NeverCheckForUpdate"}}
# What the page shows for a widget that cannot render (e.g. a JS/Python version mismatch) or a cell that raised.
SHOWN_ERRORS = ("Error displaying widget", "Failed to load model class", "Failed to create view",
                 "Could not create a view", "Traceback (most recent call last)")
# Generous limits: on a loaded 2-core machine, with a cold numba cache (a fresh clone), everything is
# several times slower than on an idle one.
SERVER_START_S = 90
RUN_ALL_S = 300
CHANGE_S = 30


def free_port():
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def wait_until(condition, timeout_s, what):
    """Poll `condition` until it holds; `what` (a string, or a function giving one) names it on a time-out."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return
        time.sleep(0.25)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what() if callable(what) else what}")


@pytest.fixture
def chromium():
    if not CHROMIUM.exists():
        reason = f"{CHROMIUM} is missing: install Debian's chromium (apt-get install chromium), as .ci/run does"
        if os.environ.get("CI"):
            pytest.fail(reason)
        pytest.skip(reason)
    return str(CHROMIUM)


@pytest.fixture
def lab(tmp_path):
    """A JupyterLab server on a copy of chapter 00; yields (url of the notebook, server log path)."""
    served = tmp_path / "notebooks"
    served.mkdir()
    shutil.copy(CHAPTER, served / CHAPTER.name)
    config_dir = tmp_path / "jupyter_config"
    config_dir.mkdir()
    (config_dir / "jupyter_lab_config.json").write_text(json.dumps(LAB_CONFIG))
    port, token = free_port(), secrets.token_hex(16)
    env = {**os.environ, "RACELAB_QUICK": "1", "JUPYTER_CONFIG_DIR": str(config_dir),
           "JUPYTERLAB_SETTINGS_DIR": str(tmp_path / "lab_settings"),
           "JUPYTER_RUNTIME_DIR": str(tmp_path / "jupyter_runtime"),
           "JUPYTERLAB_WORKSPACES_DIR": str(tmp_path / "lab_workspaces")}
    env.pop("RACELAB_TRACK", None)
    env.pop("MPLBACKEND", None)  # the kernel's inline backend draws the figures
    log_path = tmp_path / "jupyter_server.log"
    command = [sys.executable, "-m", "jupyterlab", "--no-browser", "--allow-root", "--ServerApp.ip=127.0.0.1",
               f"--ServerApp.port={port}", "--ServerApp.port_retries=0", f"--IdentityProvider.token={token}",
               f"--ServerApp.root_dir={served}"]
    base = f"http://127.0.0.1:{port}"
    with open(log_path, "w") as log:
        server = subprocess.Popen(command, env=env, cwd=served, stdout=log, stderr=subprocess.STDOUT,
                                  start_new_session=True)
    try:
        wait_until(lambda: server.poll() is not None or answers(f"{base}/api/status?token={token}"),
                   SERVER_START_S, f"the Jupyter server (log: {log_path})")
        assert server.poll() is None, f"the Jupyter server exited: {log_path.read_text()[-2000:]}"
        yield f"{base}/lab/tree/{CHAPTER.name}?token={token}", log_path
    finally:
        stop_server(server, f"{base}/api/shutdown?token={token}")


LOCAL = urllib.request.build_opener(urllib.request.ProxyHandler({}))  # 127.0.0.1 never goes through a proxy


def answers(url):
    try:
        with LOCAL.open(url, timeout=2) as response:
            return response.status == 200
    except OSError:
        return False


def stop_server(server, shutdown_url):
    """Ask the server to shut down (it stops its kernels), then make sure its process group is gone."""
    try:
        LOCAL.open(urllib.request.Request(shutdown_url, method="POST"), timeout=5).close()
        server.wait(timeout=20)
    except (OSError, subprocess.TimeoutExpired):
        pass
    if server.poll() is None:
        os.killpg(server.pid, signal.SIGKILL)
        server.wait()


def kernel_idle(page):
    """The status bar reads "Python 3 (ipykernel) | Idle" (the toolbar's indicator says idle too early)."""
    return page.locator(".jp-StatusBar-TextItem", has_text="| Idle").count() == 1


def run_all_cells(page, code_cells):
    """Run > Run All Cells from the menu, then wait for every code cell to have run and the kernel to idle."""
    wait_until(lambda: kernel_idle(page), SERVER_START_S, "the kernel to start")
    page.locator(".lm-MenuBar-item", has_text="Run").first.click()
    page.locator(".lm-Menu-item", has_text="Run All Cells").first.click()

    def finished():
        numbered = [p for p in texts(page, ".jp-CodeCell .jp-InputPrompt") if p.strip().strip("[]:").isdigit()]
        return len(numbered) == code_cells and kernel_idle(page)

    wait_until(finished, RUN_ALL_S, lambda: f"all {code_cells} code cells to run and the kernel to be idle "
               f"(prompts: {texts(page, '.jp-CodeCell .jp-InputPrompt')})")


def texts(page, selector):
    """The DOM text of every match; innerText is empty for cells scrolled out of view (content-visibility)."""
    return page.locator(selector).evaluate_all("nodes => nodes.map(node => node.textContent)")


def driving_console(page):
    """The output of the driving-by-hand cell (the widget box with the step button), once it has rendered."""
    console = page.locator(".jp-OutputArea-output .widget-vbox").filter(has=page.locator("button", has_text="step"))

    def shown_errors():
        notebook_text = "".join(texts(page, ".jp-Notebook"))
        return [error for error in SHOWN_ERRORS if error in notebook_text]

    wait_until(lambda: console.count() or shown_errors(), CHANGE_S, "the driving console to render")
    assert not shown_errors(), f"the notebook shows {shown_errors()}"
    console.first.locator("img").wait_for()
    console.first.scroll_into_view_if_needed()
    return console.first


def status_text(console):
    return console.locator(".widget-label").filter(has_text="t = ").first.text_content()


def sim_time(text):
    """The simulated time in the console's status line, 't = 1.23 s, speed ...'."""
    return float(text.split("t = ", 1)[1].split(" s", 1)[0])


def slider_readout(console, description):
    slider = console.locator(".widget-slider").filter(has=console.page.locator("label", has_text=description))
    return slider.first.locator(".widget-readout")


def set_slider(console, description, value):
    """Type a value into a slider's editable readout, as a student can, and confirm with Enter."""
    readout = slider_readout(console, description)
    readout.click()
    readout.press("Control+a")
    readout.type(str(value))
    readout.press("Enter")
    wait_until(lambda: readout.text_content().strip() == str(value), CHANGE_S, f"{description} to read {value}")


def press(console, button):
    """Click a console button; the kernel redraws, and the status line changes. Returns the simulated time."""
    before = status_text(console)
    console.locator("button", has_text=button).click()
    wait_until(lambda: status_text(console) != before, CHANGE_S, f"the status line to change after '{button}'")
    return sim_time(status_text(console))


def drive(console):
    """Press step, make each press go three times as far with the steps/press slider, press step again."""
    assert sim_time(status_text(console)) == 0.0, status_text(console)
    per_press = int(slider_readout(console, "steps/press").text_content())
    image = console.locator("img").first.get_attribute("src")
    after_one = press(console, "step")
    assert after_one > 0.0, status_text(console)
    assert console.locator("img").first.get_attribute("src") != image, "the view did not redraw after 'step'"
    set_slider(console, "steps/press", 3 * per_press)
    after_two = press(console, "step")
    # t = control steps x dt, shown to 0.01 s: the kernel stepped per_press, then 3 x per_press steps.
    assert after_two == pytest.approx(4 * after_one, abs=0.011), status_text(console)
    assert "speed 0.00 m/s" not in status_text(console), status_text(console)


@pytest.mark.slow
@pytest.mark.browser
@pytest.mark.timeout(600)
def test_jupyterlab_runs_chapter00_and_the_console_drives(chromium, lab, tmp_path):
    from playwright.sync_api import sync_playwright

    url, server_log = lab
    code_cells = sum(cell["cell_type"] == "code" for cell in json.loads(CHAPTER.read_text())["cells"])
    screenshot = tmp_path / "jupyterlab_chapter00.png"
    browser_console = []
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=chromium, args=CHROMIUM_ARGS)
        page = browser.new_page(viewport={"width": 1400, "height": 1000})
        page.on("console", lambda message: browser_console.append(f"{message.type}: {message.text}"))
        try:
            page.goto(url, timeout=SERVER_START_S * 1000)
            run_all_cells(page, code_cells)
            console = driving_console(page)
            drive(console)
            print(f"driven by hand in JupyterLab: {status_text(console)}")
            console.scroll_into_view_if_needed()
            page.screenshot(path=str(screenshot))
            assert press(console, "reset") == 0.0, status_text(console)
        except Exception:
            page.screenshot(path=str(screenshot))
            print("browser console:", *browser_console[-30:], sep="\n  ")
            raise
        finally:
            print(f"screenshot: {screenshot}\nserver log: {server_log}")
            browser.close()

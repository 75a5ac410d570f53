"""The static viewer: pages, escaping, frames, and (marked ``browser``) a real headless Chromium.

The run folder comes from ``tests/report/run_fixture.py`` (a stop, a deviation, a no-stop
whose raw reply tries to inject ``<script>``, an early stop with a frame missing, an error,
plus a closed-loop variant). Checked: the pages, links and frames, that no address leaves the
site, the escaping, the tables and markers, the compare and closed-loop pages, the command, and
a site built from a real ``agrivln eval --method random`` run.

The browser tests (skipped when there is no ``chromium`` on the path; ``apt-get install -y
chromium``) start Debian's Chromium headless and drive it over the DevTools protocol with
``websockets`` (no Playwright, no browser download): the run page's sort and filter, the strip
and dots of an episode page, the keys ``→``, ``←``, ``End`` and ``]``, that injected script
never runs, and that the cursor of a compare page moves both runs. Screenshots go to
``test-artifacts/`` (``run_page.png``, ``episode_page.png``, ``compare_page.png``).
"""

from __future__ import annotations

import base64
import contextlib
import json
import shutil
import subprocess
import sys
import tempfile
import time
import urllib.request
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote

import pytest
from PIL import Image
from typer.testing import CliRunner

sys.path.insert(0, str(Path(__file__).parent))

import run_fixture

from agrivln.cli import app
from agrivln.evaluation import RunFolderError
from agrivln.report import render_site

ARTIFACTS = Path(__file__).resolve().parents[2] / "test-artifacts"


class _Elements(HTMLParser):
    """Every start tag with its attributes, and the text of <script> elements."""

    def __init__(self) -> None:
        super().__init__()
        self.tags: list[tuple[str, dict[str, str | None]]] = []
        self.scripts: list[tuple[dict[str, str | None], str]] = []
        self._in_script: dict[str, str | None] | None = None

    def handle_starttag(self, tag, attrs):
        self.tags.append((tag, dict(attrs)))
        if tag == "script":
            self._in_script = dict(attrs)
            self.scripts.append((self._in_script, ""))

    def handle_endtag(self, tag):
        if tag == "script":
            self._in_script = None

    def handle_data(self, data):
        if self._in_script is not None:
            attrs, text = self.scripts[-1]
            self.scripts[-1] = (attrs, text + data)


def parse(path: Path) -> _Elements:
    parser = _Elements()
    parser.feed(path.read_text(encoding="utf-8"))
    return parser


def panel_data(page: Path) -> list[dict]:
    return [
        json.loads(text)
        for attrs, text in parse(page).scripts
        if attrs.get("type") == "application/json" and attrs.get("class") == "viewer-data"
    ]


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("viewer")
    run = run_fixture.write_run(root)
    # A self-contained site (frames copied in); the default, frames linked, is tested below.
    return render_site(run, root / "site", copy_frames=True).parent


def test_site_has_run_page_episode_pages_assets_and_small_frames(site: Path) -> None:
    assert (site / "index.html").is_file()
    assert (site / "assets" / "viewer.js").is_file() and (site / "assets" / "viewer.css").is_file()
    for eid in ("farm_1", "greenhouse_2", "forest_3", "garden_5", "mountain_4"):
        assert (site / "episodes" / f"{eid}.html").is_file()
    frames = list((site / "frames").rglob("*.jpg"))
    assert len(frames) > 50
    with Image.open(frames[0]) as img:
        assert img.width <= 320
    data = panel_data(site / "episodes" / "farm_1.html")[0]
    assert len(data["steps"]) == 31
    assert all(
        s["frame_url"] and (site / "episodes" / s["frame_url"]).is_file() for s in data["steps"]
    )


def test_nothing_is_fetched_from_outside_the_site(site: Path) -> None:
    for page in site.rglob("*.html"):
        for tag, attrs in parse(page).tags:
            for key in ("src", "href"):
                value = attrs.get(key)
                if value:
                    assert "://" not in value and not value.startswith("//"), (page, tag, value)
                    if not value.startswith("#"):
                        target = (page.parent / value.split("#")[0]).resolve()
                        assert target.exists(), (page, value)


def test_model_text_cannot_inject_html(site: Path) -> None:
    page = site / "episodes" / "forest_3.html"
    text = page.read_text(encoding="utf-8")
    assert run_fixture.INJECTION not in text
    assert "<b>gate</b>" not in text and "&lt;b&gt;gate&lt;/b&gt;" in text
    parsed = parse(page)
    for attrs, _ in parsed.scripts:
        assert attrs.get("type") == "application/json" or attrs.get("src", "").endswith(
            "assets/viewer.js"
        )
    assert not [a for t, a in parsed.tags if t == "img" and a.get("src") == "x"]
    assert not [a for _, a in parsed.tags if any(k.startswith("on") for k in a)]
    steps = panel_data(page)[0]["steps"]
    assert run_fixture.INJECTION in steps[5]["raw_reply"]  # shown faithfully, as text
    assert "</script> tags" in steps[5]["thought"]


def test_run_page_tables_errors_and_episode_list(site: Path) -> None:
    text = (site / "index.html").read_text(encoding="utf-8")
    assert "Comparison (paper layout)" in text and "By scene" in text
    assert ">0.25<" in text  # SR over the four scored episodes
    assert "APITimeoutError after 3 retries" in text
    rows = [a for t, a in parse(site / "index.html").tags if t == "tr" and "data-episode" in a]
    assert [r["data-episode"] for r in rows] == [
        "farm_1",
        "greenhouse_2",
        "forest_3",
        "mountain_4",
        "garden_5",
    ]
    assert {r["data-outcome"] for r in rows} == {"stop", "deviation", "no_stop", "error"}
    assert "torn_9" not in text
    assert text.count('<svg class="chart"') == 3


def test_episode_page_marks_stop_deviation_states_and_missing_frame(site: Path) -> None:
    farm = (site / "episodes" / "farm_1.html").read_text(encoding="utf-8")
    assert "agent STOP 6.0 s" in farm and "expert STOP 6.0 s" in farm
    assert 'class="dot done"' in farm and 'class="dot doing"' in farm
    greenhouse = (site / "episodes" / "greenhouse_2.html").read_text(encoding="utf-8")
    assert "deviation at 0.4 s" in greenhouse and 'class="dot pending"' in greenhouse
    garden_steps = panel_data(site / "episodes" / "garden_5.html")[0]["steps"]
    assert garden_steps[3]["frame_url"] is None and garden_steps[2]["frame_url"]
    assert "frame missing" in (site / "episodes" / "garden_5.html").read_text(encoding="utf-8")
    mountain = (site / "episodes" / "mountain_4.html").read_text(encoding="utf-8")
    assert "badge error" in mountain and "APITimeoutError" in mountain
    body = [a for t, a in parse(site / "episodes" / "greenhouse_2.html").tags if t == "body"][0]
    assert body["data-prev"] == "farm_1.html" and body["data-next"] == "forest_3.html"


def test_unreadable_frame_gives_a_placeholder(tmp_path: Path) -> None:
    run = run_fixture.write_run(tmp_path)
    (tmp_path / "a2a" / "farm_1" / "frames" / "frame_0'2.jpg").write_bytes(b"not a jpeg")
    index = render_site(run)
    assert index == run / "site" / "index.html"
    steps = panel_data(run / "site" / "episodes" / "farm_1.html")[0]["steps"]
    assert steps[1]["frame_url"] is None and steps[0]["frame_url"]


def test_two_runs_give_compare_pages(tmp_path: Path) -> None:
    a = run_fixture.write_run(tmp_path, name="a")
    b = run_fixture.write_run(
        tmp_path, name="b", dataset=tmp_path / "a2a", method="random", models={}
    )
    index = render_site([a, b], tmp_path / "site", copy_frames=True)
    site = index.parent
    assert (site / "run-1" / "index.html").is_file() and (
        site / "run-2" / "episodes" / "farm_1.html"
    ).is_file()
    page = site / "compare" / "farm_1.html"
    assert len(panel_data(page)) == 2
    overview = index.read_text(encoding="utf-8")
    assert "compare/farm_1.html" in overview and "random" in overview
    # Both runs read the same dataset frames: each is copied into the site once.
    used = {
        (eid, st["frame"])
        for eid in a_ids(a)
        for st in json.loads((a / "episodes" / f"{eid}.json").read_text())["steps"]
    }
    used -= {("garden_5", "frame_0'6.jpg")}  # missing from the dataset
    assert len(list((site / "frames").rglob("*.jpg"))) == len(used)
    assert (
        'href="../../compare/farm_1.html"'
        in (site / "run-1" / "episodes" / "farm_1.html").read_text()
    )


def a_ids(run: Path) -> list[str]:
    return sorted(p.stem for p in (run / "episodes").glob("*.json"))


def test_closed_loop_run_shows_trajectory_and_run_frames(tmp_path: Path) -> None:
    run = run_fixture.write_run(tmp_path, closed_loop=True)
    site = render_site(run).parent
    text = (site / "episodes" / "farm_1.html").read_text(encoding="utf-8")
    assert '<svg class="trajectory"' in text and 'class="pose"' in text
    data = panel_data(site / "episodes" / "farm_1.html")[0]
    assert len(data["poses"]) == 31
    # Frames come from RUN_DIR/frames (village pictures), not from the dataset.
    url = data["steps"][0]["frame_url"]
    assert url and (site / "episodes" / unquote(url)).resolve().is_file()
    assert (site / "episodes" / unquote(url)).resolve().is_relative_to(run.resolve() / "frames")


def test_cli_view_writes_site_and_reports_bad_folder(tmp_path: Path) -> None:
    run = run_fixture.write_run(tmp_path)
    result = CliRunner().invoke(app, ["view", str(run), "--out", str(tmp_path / "out")])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "out" / "index.html").is_file()
    result = CliRunner().invoke(app, ["view", str(tmp_path / "nothing")])
    assert result.exit_code == 2
    with pytest.raises(RunFolderError, match=r"manifest\.json"):
        render_site(tmp_path / "nothing")


# ----------------------------------------------------------------------------- browser

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


class Chromium:
    """A headless Chromium driven through the DevTools protocol (websockets, no Playwright)."""

    def __init__(self, executable: str) -> None:
        from websockets.sync.client import connect

        self.profile = tempfile.mkdtemp(prefix="agrivln-chromium-")
        self.proc = subprocess.Popen(
            [
                executable, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
                "--disable-background-networking", "--disable-component-update", "--disable-sync",
                "--disable-extensions", "--allow-file-access-from-files", f"--user-data-dir={self.profile}",
                "--remote-debugging-port=0", "--window-size=1400,1000", "about:blank",
            ],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )  # fmt: skip
        port_file = Path(self.profile) / "DevToolsActivePort"
        deadline = time.monotonic() + 30
        while not port_file.exists() or not port_file.read_text().strip():
            if time.monotonic() > deadline or self.proc.poll() is not None:
                self.close()
                raise RuntimeError("chromium did not start")
            time.sleep(0.05)
        port = int(port_file.read_text().split()[0])
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=10) as resp:
            targets = [t for t in json.load(resp) if t.get("type") == "page"]
        url = targets[0]["webSocketDebuggerUrl"]
        try:  # websockets >= 16 warns unless told that a plain connection is meant
            self.ws = connect(url, max_size=None, open_timeout=10, legacy=True)
        except TypeError:
            self.ws = connect(url, max_size=None, open_timeout=10)
        self._id = 0
        self.events: list[dict] = []
        self.send("Page.enable")
        self.send("Runtime.enable")

    def send(self, method: str, params: dict | None = None) -> dict:
        self._id += 1
        self.ws.send(json.dumps({"id": self._id, "method": method, "params": params or {}}))
        while True:
            message = json.loads(self.ws.recv(timeout=30))
            if message.get("id") == self._id:
                if "error" in message:
                    raise RuntimeError(f"{method}: {message['error']}")
                return message.get("result", {})
            self.events.append(message)

    def wait_event(self, name: str, timeout_s: float = 20) -> dict:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for k, event in enumerate(self.events):
                if event.get("method") == name:
                    return self.events.pop(k)
            self.events.append(json.loads(self.ws.recv(timeout=deadline - time.monotonic())))
        raise TimeoutError(name)

    def open(self, path: Path, fragment: str = "") -> None:
        self.events.clear()
        url = path.resolve().as_uri() + (f"#{fragment}" if fragment else "")
        self.send("Page.navigate", {"url": url})
        self.wait_event("Page.loadEventFired")

    def js(self, expression: str):
        result = self.send("Runtime.evaluate", {"expression": expression, "returnByValue": True})
        if "exceptionDetails" in result:
            raise RuntimeError(result["exceptionDetails"])
        return result["result"].get("value")

    def press(self, key: str, code: str, key_code: int = 0) -> None:
        for kind in ("keyDown", "keyUp"):
            params = {"type": kind, "key": key, "code": code, "windowsVirtualKeyCode": key_code}
            if kind == "keyDown" and len(key) == 1:
                params["text"] = key
            self.send("Input.dispatchKeyEvent", params)

    def screenshot(self, path: Path, width: int = 1400, height: int = 1000) -> Path:
        self.send(
            "Emulation.setDeviceMetricsOverride",
            {"width": width, "height": height, "deviceScaleFactor": 1, "mobile": False},
        )
        data = self.send("Page.captureScreenshot", {"format": "png"})["data"]
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(base64.b64decode(data))
        return path

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.ws.close()
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        shutil.rmtree(self.profile, ignore_errors=True)


@pytest.fixture(scope="module")
def browser():
    if CHROMIUM is None:
        pytest.skip("no chromium on PATH (apt-get install -y chromium)")
    try:
        import websockets.sync.client  # noqa: F401
    except ImportError:
        pytest.skip("the websockets package is needed to drive chromium")
    try:
        chrome = Chromium(CHROMIUM)
    except (RuntimeError, OSError) as exc:  # a browser that cannot start here is not a viewer bug
        pytest.skip(f"{CHROMIUM} did not start headless: {exc}")
    try:
        yield chrome
    finally:
        chrome.close()


def _wait_for(browser: Chromium, expression: str, timeout_s: float = 10):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = browser.js(f"document.readyState === 'complete' && document.body && ({expression})")
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {expression}")


@pytest.mark.browser
def test_browser_run_page_sorts_and_filters(browser: Chromium, site: Path) -> None:
    browser.open(site / "index.html")
    assert (
        _wait_for(browser, "document.getElementById('filter-count').textContent")
        == "5 of 5 episodes"
    )
    assert browser.js("document.querySelectorAll('table.report').length") == 3
    browser.js("document.querySelector('th[data-key=ne]').click()")
    browser.js("document.querySelector('th[data-key=ne]').click()")  # descending
    first = browser.js("document.querySelector('#episodes tbody tr').getAttribute('data-episode')")
    assert first == "greenhouse_2"  # NE 6.44, the largest
    browser.js(
        "var s=document.getElementById('filter-outcome'); s.value='stop';"
        "s.dispatchEvent(new Event('input'))"
    )
    assert browser.js("document.getElementById('filter-count').textContent") == "2 of 5 episodes"
    browser.screenshot(ARTIFACTS / "run_page.png", height=1400)


@pytest.mark.browser
def test_browser_episode_page_strip_dots_and_keys(browser: Chromium, site: Path) -> None:
    browser.open(site / "episodes" / "farm_1.html")
    assert _wait_for(browser, "document.body.getAttribute('data-step')") == "0"
    assert browser.js("document.querySelectorAll('.strip .card').length") == 31
    assert browser.js("document.querySelectorAll('.strip .card .dot').length") == 62
    assert browser.js("document.querySelectorAll('.strip img').length") == 31
    loaded = "Array.from(document.querySelectorAll('.detail .big img')).every(i => i.complete && i.naturalWidth > 0)"
    assert _wait_for(browser, loaded)
    browser.press("ArrowRight", "ArrowRight", 39)
    browser.press("ArrowRight", "ArrowRight", 39)
    assert browser.js("document.body.getAttribute('data-step')") == "2"
    assert browser.js("document.querySelector('.card.current').getAttribute('data-step')") == "2"
    assert browser.js("document.querySelector('[data-field=time]').textContent") == "0.4 s"
    cursor_x = browser.js(
        "Number(document.querySelector('svg.timeline .cursor').getAttribute('x'))"
    )
    data = panel_data(site / "episodes" / "farm_1.html")[0]
    assert cursor_x == pytest.approx(data["x0"] + 2 * data["cw"])
    browser.press("ArrowLeft", "ArrowLeft", 37)
    assert browser.js("document.body.getAttribute('data-step')") == "1"
    browser.press("End", "End", 35)
    assert browser.js("document.body.getAttribute('data-step')") == "30"
    assert "STOP" in browser.js("document.querySelector('[data-field=action]').textContent")
    browser.js(
        "document.querySelector('svg.timeline .col[data-step=\"7\"]').dispatchEvent(new MouseEvent('click'))"
    )
    assert browser.js("document.body.getAttribute('data-step')") == "7"
    browser.js("document.querySelector('.card[data-step=\"16\"]').click()")
    assert browser.js("location.hash") == "#step-16"
    browser.screenshot(ARTIFACTS / "episode_page.png")
    browser.press("]", "BracketRight", 221)
    assert _wait_for(
        browser,
        "location.pathname.endsWith('greenhouse_2.html') && document.readyState === 'complete'",
    )


@pytest.mark.browser
def test_browser_injected_script_never_runs(browser: Chromium, site: Path) -> None:
    browser.open(site / "episodes" / "forest_3.html", "step-5")
    assert _wait_for(browser, "document.body.getAttribute('data-step')") == "5"
    assert browser.js("typeof window.__pwned") == "undefined"
    raw = browser.js("document.querySelector('[data-field=raw]').textContent")
    assert run_fixture.INJECTION in raw
    assert browser.js("document.querySelectorAll('img[src=x]').length") == 0


@pytest.mark.browser
def test_browser_compare_page_moves_both_runs(browser: Chromium, tmp_path: Path) -> None:
    a = run_fixture.write_run(tmp_path, name="a")
    b = run_fixture.write_run(
        tmp_path, name="b", dataset=tmp_path / "a2a", method="random", models={}
    )
    site = render_site([a, b], tmp_path / "site").parent
    browser.open(site / "compare" / "farm_1.html")
    assert _wait_for(browser, "document.body.getAttribute('data-step')") == "0"
    browser.press("ArrowRight", "ArrowRight", 39)
    assert browser.js("document.querySelectorAll('.card.current[data-step=\"1\"]').length") == 2
    browser.screenshot(ARTIFACTS / "compare_page.png")


def test_view_a_real_run_of_the_random_method(tmp_path: Path) -> None:
    pytest.importorskip("agrivln.evaluation")
    dataset = run_fixture.write_dataset(tmp_path / "a2a")
    run = tmp_path / "run"
    result = CliRunner().invoke(
        app,
        ["eval", "--dataset", str(dataset), "--method", "random", "--out", str(run), "--seed", "3"],
    )
    assert result.exit_code == 0, result.output
    site = render_site(run).parent
    records = sorted((run / "episodes").glob("*.json"))
    assert records
    for path in records:
        record = json.loads(path.read_text(encoding="utf-8"))
        page = site / "episodes" / f"{record['episode']}.html"
        data = panel_data(page)[0]
        assert len(data["steps"]) == len(record["steps"]) > 0
        assert all(s["frame_url"] for s in data["steps"])  # every frame found in the dataset
    rows = [a for t, a in parse(site / "index.html").tags if t == "tr" and "data-episode" in a]
    assert len(rows) == len(records)


def test_odd_records_never_crash_the_site(tmp_path: Path) -> None:
    run = run_fixture.write_run(tmp_path)
    episodes = run / "episodes"
    (episodes / "village_7.json").write_text("[1, 2", encoding="utf-8")  # torn record
    (episodes / "village_8.json").write_text(
        json.dumps(
            {
                "episode": "village_8",
                "steps": [
                    {"step": 0, "action": None, "subtask_states": None, "usage": None},
                    "not a step",
                    {"frame": "../../etc/passwd", "time_s": 0.4, "raw_reply": None},
                ],
                "labels": [{"action": "[FORWARD]"}],
                "subtask_list": None,
                "score": None,
            }
        ),
        encoding="utf-8",
    )
    site = render_site(run).parent
    for torn in ("village_7", "village_8"):  # each says why, and shows nothing of itself
        page = (site / "episodes" / f"{torn}.html").read_text()
        assert "This record is unreadable" in page and "viewer-data" not in page
    assert "subtask_list: Input should be a valid list" in (
        site / "episodes" / "village_8.html"
    ).read_text()
    outcomes = {
        a["data-episode"]: a["data-outcome"]
        for t, a in parse(site / "index.html").tags
        if t == "tr" and "data-episode" in a
    }
    assert outcomes["village_8"] == "unfinished" and outcomes["village_7"] == "unfinished"


def test_run_page_says_no_model_instead_of_none(tmp_path: Path) -> None:
    from agrivln.report import load_run
    from agrivln.report._run_page import manifest_html

    run = run_fixture.write_run(tmp_path, method="random", models={"llm": None, "vlm": None})
    text = manifest_html(load_run(run))
    assert "none (no model)" in text and "None" not in text
    mixed = run_fixture.write_run(tmp_path, name="mixed", models={"llm": None, "vlm": "openai:x"})
    assert "vlm: openai:x" in manifest_html(load_run(mixed))
    assert "llm:" not in manifest_html(load_run(mixed))


def test_header_links_are_visibly_separated() -> None:
    from importlib.resources import files

    css = files("agrivln.report").joinpath("assets/viewer.css").read_text(encoding="utf-8")
    assert "header.top nav a + a" in css  # "run | all runs | compare runs", not one phrase

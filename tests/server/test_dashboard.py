"""The dashboard in a real browser: headless Chromium on a real ``rigsync serve``
(the built-in sim rig), read as a person reads it: the pixels of a screenshot,
the messages it shows, and what the rig says through the API afterwards."""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from typing import Any
from urllib.parse import quote

import httpx
import numpy as np
import pytest

from tests.conftest import free_port
from tests.server.browser import (
    TOKEN,
    Service,
    crop,
    decode_png,
    launch,
    near_colour,
    require_browser,
)
from tests.serving import sim_at
from tests.waiting import wait_until

TRACE = (0x35, 0xD0, 0xFF)  # the scan plots' colour for returns
BOX_M = 4.0  # the sim scene: a box straight ahead at 4 m, a wall at 12 m
WALL_M = 12.0
LIVE_S = 30.0  # how long the page may take to show live data on a loaded machine


@pytest.fixture(scope="module")
def service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Service]:
    """The built-in sim rig at 5 Hz and 376x240: the page has results to draw,
    and the CPU is left to the browser and the tests beside it."""
    require_browser()
    path = tmp_path_factory.mktemp("dashboard") / "rigs.yaml"
    # with a Foxglove live view, that the page links to
    path.write_text(sim_at(5.0, small=True) + f"service:\n  foxglove: {{port: {free_port()}}}\n")
    svc = Service(free_port(), config=path)
    svc.start()
    try:
        yield svc
    finally:
        svc.close()


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    require_browser()
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        chromium = launch(p)
        try:
            yield chromium
        finally:
            chromium.close()


class Page:
    """A browser tab on the dashboard, and every console error it logged."""

    def __init__(self, browser: Any, service: Service, width: int = 1280) -> None:
        self.context = browser.new_context(
            viewport={"width": width, "height": 900}, device_scale_factor=1
        )
        self.page = self.context.new_page()
        self.errors: list[str] = []
        self.page.on(
            "console",
            lambda m: self.errors.append(f"console: {m.text}") if m.type == "error" else None,
        )
        self.page.on("pageerror", lambda e: self.errors.append(f"pageerror: {e}"))
        self.page.set_default_timeout(LIVE_S * 1000)
        self.service = service
        self.page.goto(service.url + "/")

    def wait_live(self) -> None:
        """Scans drawn and all three views showing a decoded frame."""
        self.page.wait_for_function("document.body.dataset.seq !== undefined")
        self.page.wait_for_function("document.getElementById('scan-horizontal').dataset.radius")
        self.page.wait_for_function(
            "['left','right','disparity'].every(v => "
            "document.getElementById('view-' + v).naturalWidth > 0)"
        )

    def close(self) -> None:
        self.context.close()


@pytest.fixture
def page(browser: Any, service: Service) -> Iterator[Page]:
    tab = Page(browser, service)
    try:
        yield tab
    finally:
        tab.close()


def trace_at(shot: np.ndarray, box: dict[str, float], x: float, y: float, r: int = 6) -> int:
    """Trace-coloured pixels within ``r`` of (x, y), canvas CSS coordinates."""
    cx, cy = round(box["x"] + x), round(box["y"] + y)
    window = shot[max(cy - r, 0) : cy + r + 1, max(cx - r, 0) : cx + r + 1]
    return int(near_colour(window, TRACE).sum())


def geometry(page: Page, canvas: str) -> tuple[dict[str, float], dict[str, Any]]:
    el = page.page.locator(f"#{canvas}")
    data = el.evaluate("c => ({...c.dataset})")
    return el.bounding_box(), data


def test_browser_asks_for_html_and_gets_the_page_others_keep_the_index(service: Service) -> None:
    html = service.client.get("/", headers={"Accept": "text/html,application/xhtml+xml,*/*;q=0.8"})
    assert html.status_code == 200 and html.headers["content-type"].startswith("text/html")
    assert 'src="static/dashboard.js"' in html.text and html.headers["vary"] == "Accept"
    plain = service.client.get("/")  # httpx sends */*
    assert plain.headers["content-type"] == "application/json"
    assert plain.json()["service"] == "rigsync"
    for accept in ("application/json", "application/json, text/html;q=0.5", "text/html;q=0"):
        r = service.client.get("/", headers={"Accept": accept})
        assert r.headers["content-type"] == "application/json" and r.json()["links"], accept
    for name, kind in [("dashboard.js", "text/javascript"), ("dashboard.css", "text/css")]:
        r = service.client.get(f"/static/{name}")
        assert r.status_code == 200 and r.headers["content-type"].startswith(kind), name
        assert r.headers["cache-control"] == "no-cache" and r.headers["etag"]
        again = service.client.get(f"/static/{name}", headers={"If-None-Match": r.headers["etag"]})
        assert again.status_code == 304 and again.content == b""
        # vendored: the page fetches nothing from anywhere but the service
        assert "http://" not in r.text and "https://" not in r.text, name
    assert "http://" not in html.text and "https://" not in html.text
    missing = service.client.get("/static/secret.py")
    assert missing.status_code == 404 and "secret.py" in missing.json()["detail"]
    assert service.client.get("/static/..%2Fapp.py").status_code == 404
    assert service.client.get("/static/index.html").status_code == 404  # the page lives at /


def test_page_loads_without_errors_and_draws_scans_and_views(page: Page) -> None:
    page.wait_live()
    page.page.wait_for_function("document.querySelector('#gauge-pairs .value').textContent !== '-'")

    # the horizontal plot: forward up, sqrt range scale; the box straight ahead at
    # 4 m is a return there, and nothing is drawn at 1 m (inside range_min 1.5 m)
    def traced() -> tuple[np.ndarray, dict[str, float], dict[str, Any]] | None:
        shot = decode_png(page.page.screenshot())
        box, g = geometry(page, "scan-horizontal")
        # a trace, not a dot: the first scans of a loaded machine can still be arriving
        return (shot, box, g) if near_colour(crop(shot, box), TRACE).sum() > 300 else None

    shot, box, g = wait_until(traced, 30, "the horizontal scan drawn as a trace")
    assert page.errors == []
    assert g["scale"] == "sqrt" and g["forward"] == "up"
    cx, cy, radius, rmax = (float(g[k]) for k in ("cx", "cy", "radius", "rangeMax"))
    assert trace_at(shot, box, cx, cy - radius * math.sqrt(BOX_M / rmax)) > 0
    assert trace_at(shot, box, cx, cy - radius * math.sqrt(1.0 / rmax)) == 0
    # the box spans 12.7 deg to the left (positive bearings) and 7.1 to the right:
    # at 10 deg left its face is 4 / cos(10) away; at 20 deg right there is only the wall
    for deg, expected in [(10.0, True), (-20.0, False)]:
        a = math.radians(deg)
        rb = radius * math.sqrt(BOX_M / math.cos(a) / rmax)
        found = trace_at(shot, box, cx - rb * math.sin(a), cy - rb * math.cos(a), r=4)
        assert (found > 0) == expected, (deg, found)
    # the wall at 12 m: 30 deg to the right it is 12 / cos(30) = 13.9 m away
    a = math.radians(-30.0)
    rw = radius * math.sqrt(WALL_M / math.cos(a) / rmax)
    assert trace_at(shot, box, cx - rw * math.sin(a), cy - rw * math.cos(a), r=8) > 0

    # the vertical plot: forward to the right; the box at 4 m on the axis
    box, g = geometry(page, "scan-vertical")
    cx, cy, radius, rmax = (float(g[k]) for k in ("cx", "cy", "radius", "rangeMax"))
    assert near_colour(crop(shot, box), TRACE).sum() > 100
    assert trace_at(shot, box, cx + radius * math.sqrt(BOX_M / rmax), cy) > 0

    # the three views hold images: textured camera frames, a colour-mapped disparity
    views = {
        v: crop(shot, page.page.locator(f"#view-{v}").bounding_box()).astype(np.int16)
        for v in ("left", "right", "disparity")
    }
    for v in ("left", "right"):
        assert views[v].std() > 10.0, v  # the sim's textured scene, not a blank box
        chroma = views[v].max(axis=-1) - views[v].min(axis=-1)
        assert np.median(chroma) < 10, v  # the mono cameras are grey
    chroma = views["disparity"].max(axis=-1) - views["disparity"].min(axis=-1)
    assert (chroma > 80).mean() > 0.2  # colour-mapped, over the ROI at least

    # "Open in Foxglove": the service's live view, on the host the page came from
    fox = page.page.locator("#foxglove")
    assert fox.is_visible() and fox.text_content() == "Open in Foxglove"
    live = page.service.client.get("/").json()["links"]["foxglove"]
    href = fox.get_attribute("href") or ""
    assert href.startswith("https://app.foxglove.dev/")
    assert "ds=foxglove-websocket" in href and f"ds.url={quote(live, safe='')}" in href


@pytest.fixture(scope="module")
def remote_service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Service]:
    """A service whose rig ``sim`` is run by an agent (``kind: remote``)."""
    from tests.server.test_remote import AgentProcess

    require_browser()
    folder = tmp_path_factory.mktemp("remote-dashboard")
    agent = AgentProcess(folder, "sim")
    path = folder / "rigs.yaml"
    path.write_text(f"rigs: [{{name: sim, kind: remote, connect: [{agent.endpoint}]}}]\n")
    svc = Service(free_port(), config=path)
    try:
        svc.start()
        yield svc
    finally:
        svc.close()
        agent.stop()


def test_a_remote_rig_is_drawn_as_a_local_one(browser: Any, remote_service: Service) -> None:
    tab = Page(browser, remote_service)
    try:
        tab.wait_live()
        tab.page.wait_for_function(
            "document.querySelector('#gauge-pairs .value').textContent !== '-'"
        )
        shot = decode_png(tab.page.screenshot())
        box, _ = geometry(tab, "scan-horizontal")
        assert near_colour(crop(shot, box), TRACE).sum() > 100  # the agent's scans, drawn
        assert tab.errors == []
    finally:
        tab.close()


def test_page_fits_a_phone(browser: Any, service: Service) -> None:
    tab = Page(browser, service, width=390)
    try:
        tab.wait_live()
        width = tab.page.evaluate("document.documentElement.scrollWidth")
        assert width <= 390  # no sideways scrolling
        box = tab.page.locator("#scan-horizontal").bounding_box()
        assert 300 <= box["width"] <= 390
        assert tab.page.locator("#exposure").is_visible()
        assert tab.errors == []
    finally:
        tab.close()


def test_exposure_changed_through_the_page_changes_the_rig(page: Page, service: Service) -> None:
    before = service.cameras()["left"]["exposure_ms"]
    wanted = round(before + 1.3, 2)
    page.wait_live()
    page.page.fill("#token", TOKEN)
    page.page.click("#token-form button[type=submit]")
    page.page.wait_for_function("document.body.dataset.settings === 'loaded'")
    assert float(page.page.input_value("#exposure")) == pytest.approx(before)  # read from the rig
    assert page.page.evaluate("sessionStorage.getItem('rigsync.token')") == TOKEN
    assert page.page.evaluate("localStorage.length") == 0
    try:
        page.page.fill("#exposure", str(wanted))
        page.page.click("#apply-camera")
        page.page.wait_for_selector("#control-ok:visible")
        cameras = wait_until(
            lambda: (c := service.cameras())["left"]["exposure_ms"] == pytest.approx(wanted) and c,
            LIVE_S,
            f"exposure {wanted} ms read back through the API",
        )
        assert cameras["right"]["exposure_ms"] == pytest.approx(wanted)
        assert page.errors == []
    finally:
        service.client.patch(
            "/rigs/sim/camera", json={"exposure_ms": before}, headers=service.auth()
        )


def test_wrong_token_shows_an_error_and_changes_nothing(page: Page, service: Service) -> None:
    before = service.cameras()
    page.wait_live()
    page.page.fill("#token", "wrong-token-0123456789abcdef")
    page.page.click("#token-form button[type=submit]")
    error = page.page.wait_for_selector("#control-error:visible")
    assert "401" in error.text_content() and "nothing was changed" in error.text_content()
    assert page.page.evaluate("sessionStorage.getItem('rigsync.token')") is None  # forgotten
    assert page.page.locator("#token-form").is_visible()  # asked again

    # a wrong token kept from before: the change goes out and is refused
    page.page.evaluate("sessionStorage.setItem('rigsync.token', 'another-wrong-token-0123')")
    page.page.fill("#exposure", str(before["left"]["exposure_ms"] + 2.0))
    with page.page.expect_response(lambda r: r.request.method == "PATCH") as answer:
        page.page.click("#apply-camera")
    assert answer.value.status == 401
    page.page.wait_for_function(
        "document.getElementById('control-error').textContent.includes('Token refused')"
    )
    assert service.cameras() == before


def test_matcher_change_applies_and_a_refused_change_names_its_field(
    page: Page, service: Service
) -> None:
    def matcher() -> dict[str, Any]:
        r = service.client.patch("/rigs/sim/matcher", json={}, headers=service.auth())
        return r.json()["settings"]

    before = matcher()["block_size"]
    wanted = before + 2  # odd stays odd
    page.wait_live()
    page.page.fill("#token", TOKEN)
    page.page.click("#token-form button[type=submit]")
    page.page.wait_for_function("document.body.dataset.settings === 'loaded'")
    assert int(page.page.input_value("#block-size")) == before
    try:
        page.page.fill("#block-size", str(wanted))
        page.page.click("#apply-matcher")
        wait_until(lambda: matcher()["block_size"] == wanted, LIVE_S, f"block_size {wanted}")
        # a manual gain while the left camera runs auto gain: the service refuses it
        cameras = service.cameras()
        assert cameras["left"]["auto_gain"] is True
        page.page.fill("#gain", str(cameras["left"]["gain"] + 10))
        page.page.click("#apply-camera")
        error = page.page.wait_for_selector("#control-error:visible")
        assert "409" in error.text_content() and "cameras.gain" in error.text_content()
        assert service.cameras() == cameras
    finally:
        service.client.patch(
            "/rigs/sim/matcher", json={"block_size": before}, headers=service.auth()
        )


def test_page_reconnects_after_the_service_restarts(page: Page, service: Service) -> None:
    page.wait_live()
    assert page.page.locator("#banner").is_hidden()
    service.stop(kill=True)
    page.page.wait_for_selector("#banner:visible")
    assert "unreachable" in page.page.text_content("#banner")
    seq_down = page.page.evaluate("document.body.dataset.seq")
    service.start()  # the same port, a new process
    page.page.wait_for_selector("#banner", state="hidden")

    def subscribed() -> bool:
        try:
            doc = service.client.get("/rigs/sim/streams").json()
        except httpx.TransportError:
            return False
        kinds = [c["kind"] for c in doc["clients"] if c["delivered"] > 0]
        return kinds.count("ws") >= 1 and kinds.count("mjpeg") >= 3

    wait_until(subscribed, LIVE_S, "the page's WebSocket and three MJPEG views on the new service")
    page.page.wait_for_function(f"document.body.dataset.seq !== {seq_down!r}")


# -- the odometry's trajectory --------------------------------------------------------------

PATH = (0xFF, 0x4F, 0xD8)  # the trajectory plot's colour for the path
ODOMETRY_CONFIG = """\
rigs:
  - kind: sim
    name: sim
    cameras: {width: 376, height: 240}
    trigger: {port: "sim://", rate_hz: 5.0}
    sim:
      supersample: 1
      motion: {path: straight, length_m: 100.0, speed_mps: 0.2, loop: false,
               roll_deg: 0.0, pitch_deg: 0.0, bob_m: 0.0}
    odometry: {enabled: true}
  - kind: sim
    name: plain
    cameras: {width: 376, height: 240}
    trigger: {port: "sim://", rate_hz: 2.0}
    sim: {supersample: 1}
"""


@pytest.fixture(scope="module")
def odometry_service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Service]:
    """A sim rig carried straight ahead (along its optical z) with odometry on,
    and a rig without odometry."""
    require_browser()
    path = tmp_path_factory.mktemp("odometry") / "rigs.yaml"
    path.write_text(ODOMETRY_CONFIG)
    svc = Service(free_port(), config=path)
    svc.start()
    try:
        yield svc
    finally:
        svc.close()


def service_auth() -> dict[str, str]:
    return {"Authorization": f"Bearer {TOKEN}"}


def path_at(shot: np.ndarray, box: dict[str, float], x: float, y: float, r: int = 5) -> int:
    """Path-coloured pixels within ``r`` of (x, y), canvas CSS coordinates."""
    cx, cy = round(box["x"] + x), round(box["y"] + y)
    window = shot[max(cy - r, 0) : cy + r + 1, max(cx - r, 0) : cx + r + 1]
    return int(near_colour(window, PATH).sum())


def test_trajectory_plot_draws_the_path_of_a_moving_rig(
    browser: Any, odometry_service: Service
) -> None:
    tab = Page(browser, odometry_service)
    try:
        tab.page.wait_for_function("document.body.dataset.odometry === 'true'")
        tab.page.wait_for_function("document.getElementById('trajectory').dataset.headSeq")
        # the page joined a rig already under way: a reset makes the next pose the
        # origin, and the page starts its path again there
        seen = odometry_service.client.get("/rigs/sim/odometry/latest").json()["seq"]
        # the page hears of a reset from its status poll, which may come after the
        # first poses of the new origin: hold the poll's news back until three have
        # come, so the page must keep them when it hears (not start its path later)
        stale = odometry_service.client.get("/rigs/sim/odometry").json()
        held, stale_answers = [True], [0]

        def status(route: Any) -> None:
            if held[0]:
                stale_answers[0] += 1
                route.fulfill(json=stale)
            else:
                route.continue_()

        tab.page.route("**/rigs/sim/odometry", status)
        reset = odometry_service.client.post("/rigs/sim/odometry/reset", headers=service_auth())
        assert reset.status_code == 200, reset.text
        tab.page.wait_for_function(
            "seen => (d => Number(d.originSeq) > seen && Number(d.points) >= 3)"
            "(document.getElementById('trajectory').dataset)",
            arg=seen,
        )
        # and one more answer from before the reset after those poses (a poll sent
        # before it, answered late): it must not make the page take them for old ones
        answered = stale_answers[0]
        deadline = time.monotonic() + 30
        while stale_answers[0] == answered:
            assert time.monotonic() < deadline, "no status poll in 30 s"
            tab.page.wait_for_timeout(100)
        tab.page.wait_for_timeout(300)
        held[0] = False
        told = f"document.body.dataset.manualResets === '{stale['manual_resets'] + 1}'"
        tab.page.wait_for_function(told)
        # forward is up: wait until the head of the path since the reset (its origin
        # a pair after the last pose before it) is 60 px above the origin; a loaded
        # machine tracks fewer pairs, and a few poses are enough for a path
        ready = (
            "seen => (d => Number(d.originSeq) > seen && Number(d.points) >= 3"
            " && Number(d.originY) - Number(d.headY) > 60)"
            "(document.getElementById('trajectory').dataset)"
        )
        # the plot's own pixels (it lies below the fold of a 900 px window), with the
        # geometry it was drawn with: the same path before and after the screenshot (a
        # busy machine may lose tracking in between, and the path starts again)
        deadline = time.monotonic() + 60
        while True:
            tab.page.wait_for_function(ready, arg=seen)
            _, before = geometry(tab, "trajectory")
            shot = decode_png(tab.page.locator("#trajectory").screenshot())
            _, g = geometry(tab, "trajectory")
            same = all(before[k] == g[k] for k in ("originSeq", "headSeq", "points"))
            if same and int(g["points"]) >= 3:
                break
            assert time.monotonic() < deadline, "no screenshot of one steady path in 60 s"
            tab.page.wait_for_timeout(200)
        box = {"x": 0.0, "y": 0.0}
        ox, oy, hx, hy = (float(g[k]) for k in ("originX", "originY", "headX", "headY"))
        assert g["frame"] == "optical" and int(g["points"]) >= 3
        rise = oy - hy
        # straight ahead: the head right above the origin, not off to a side
        assert abs(hx - ox) < 0.1 * rise + 3, (ox, hx, rise)
        # the path is drawn from the origin to the head, and nowhere beside it
        # the first pose: at most a step of the path away (a loaded machine tracks fewer
        # pairs, so its steps are longer than a pair's)
        step = rise / max(int(g["points"]) - 1, 1)
        assert path_at(shot, box, ox, oy, r=max(12, round(1.5 * step))) > 0, (rise, g["points"])
        assert path_at(shot, box, hx, hy) > 0
        assert path_at(shot, box, (ox + hx) / 2, (oy + hy) / 2) > 0
        assert path_at(shot, box, (ox + hx) / 2 + 40, (oy + hy) / 2) == 0
        assert path_at(shot, box, ox, oy + 40) == 0  # nothing behind the start
        # the head's height over the origin is the pose's z at the plot's scale
        z = (oy - hy) / float(g["scale"])
        latest = odometry_service.client.get("/rigs/sim/odometry/latest").json()
        assert 0.05 < z <= latest["position"][2] + 1e-6, (z, latest["position"])
        labels = tab.page.locator("#odometry-panel").inner_text()
        assert "Trajectory" in labels and "pnp" in labels
        assert tab.errors == []
        # a rig without odometry: no plot
        tab.page.click("#rig-list button[data-rig=plain]")
        tab.page.wait_for_function("document.body.dataset.odometry === 'false'")
        assert tab.page.locator("#odometry-panel").is_hidden()
    finally:
        tab.close()


@pytest.fixture(scope="module")
def closed_service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Service]:
    """The built-in sim rig on a service closed to readers without the token."""
    require_browser()
    path = tmp_path_factory.mktemp("closed") / "rigs.yaml"
    path.write_text(
        "service: {read_only_open: false}\n"
        "rigs:\n"
        "  - {kind: sim, name: sim, cameras: {width: 376, height: 240},"
        " trigger: {port: 'sim://', rate_hz: 5.0}, sim: {supersample: 1}}\n"
    )
    svc = Service(free_port(), config=path)
    svc.client.headers.update(svc.auth())  # the fixture's own reads carry the token
    svc.start()
    try:
        yield svc
    finally:
        svc.close()


def test_a_service_closed_to_readers_shows_its_rigs_once_the_token_is_given(
    browser: Any, closed_service: Service
) -> None:
    tab = Page(browser, closed_service)
    try:
        # the page and its files load; its reads are refused until the token is given
        tab.page.wait_for_function("document.body.dataset.locked === 'true'")
        assert tab.page.locator("#locked").is_visible()
        assert tab.page.locator("#rig-list button").count() == 0
        assert tab.page.evaluate("document.getElementById('view-left').naturalWidth") == 0
        tab.page.fill("#token", TOKEN)
        tab.page.click("#token-form button[type=submit]")
        # images (MJPEG) and the scans (WebSocket) cannot carry the header: the cookie does
        tab.wait_live()
        assert tab.page.locator("#locked").is_hidden()
        (cookie,) = [c for c in tab.context.cookies() if c["name"] == "rigsync_read"]
        assert cookie["httpOnly"] and cookie["sameSite"] == "Strict"
        assert TOKEN not in cookie["value"] and cookie["expires"] == -1  # the session's only
        # the cookie reads; it never changes a rig (a change still needs the header)
        status = tab.page.evaluate(
            "async () => (await fetch('rigs/sim/stop', {method: 'POST'})).status"
        )
        assert status == 401
        assert closed_service.client.get("/rigs/sim").json()["state"] == "running"
        # refused loads before the token are the only console errors
        assert all("401" in e for e in tab.errors), tab.errors
        # forgetting the token drops the cookie too: the page is closed again
        tab.page.click("#forget")
        tab.page.wait_for_function("document.body.dataset.locked === 'true'")
        assert [c for c in tab.context.cookies() if c["name"] == "rigsync_read"] == []
    finally:
        tab.close()

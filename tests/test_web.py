"""mowerd-web in a real browser (Debian's chromium, driven by Playwright) against the live SIL.

One ``mowerctl sil-live`` (the demo orchard, IA*) and one ``mowerd-web`` with the orchard's
field serve the whole module;
the tests run in file order and each leaves the machine at rest.  Screenshots go to
``MOWERD_WEB_SCREENSHOTS`` (docs/ for the pictures in docs/operator.md), else to tmp.
Most pages bypass the app's Content-Security-Policy (Playwright's ``wait_for_function``
evaluates strings); the login test's page keeps it, and sees the live map work under it.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import shapely
from helpers import mission_path, wait_until
from live_sil import LiveSil
from vcan.silproc import straight_path
from web_rig import USERS, HttpClient, WebProcess, chromium, chromium_missing

from daemon.config import load_config
from daemon.paths.codec import dump_path
from daemon.paths.model import PathSegment, ReferencePath
from daemon.planning import demo_orchard_file
from daemon.planning.fields import dump_boundary, load_field
from daemon.web import geometry
from drivers.gnss.enu import GeoOrigin

pytestmark = pytest.mark.web

MISSING = chromium_missing()
if MISSING and not os.environ.get("CI"):
    pytest.skip(MISSING, allow_module_level=True)


@pytest.fixture(scope="module")
def sil(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveSil]:
    live = LiveSil(tmp_path_factory.mktemp("web") / "sil")
    try:
        live.wait_ready()
        yield live
    finally:
        live.close()


@pytest.fixture(scope="module")
def web(sil: LiveSil) -> Iterator[WebProcess]:
    proc = WebProcess(sil, sil.dir.parent / "web", "--field", str(demo_orchard_file()))
    try:
        yield proc
    finally:
        proc.close()


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = chromium(p)
        try:
            yield b
        finally:
            b.close()


@pytest.fixture(scope="module")
def shots(tmp_path_factory: pytest.TempPathFactory) -> Path:
    target = os.environ.get("MOWERD_WEB_SCREENSHOTS")
    return Path(target) if target else tmp_path_factory.mktemp("shots")


def log_in(browser: Any, web: WebProcess, name: str = "op") -> Any:
    page = browser.new_page(viewport={"width": 1280, "height": 800}, bypass_csp=True)
    page.goto(web.url + "/login")
    page.fill("input[name=username]", name)
    page.fill("input[name=password]", USERS[name][1])
    page.click("#login-submit")
    page.wait_for_url("**/map")
    return page


@pytest.fixture(scope="module")
def page(browser: Any, web: WebProcess) -> Iterator[Any]:
    p = log_in(browser, web)
    yield p
    p.close()


def browser_state(page: Any) -> str:
    return page.text_content("#state") or ""


def wait_state(page: Any, state: str) -> None:
    page.wait_for_function(f"document.getElementById('state').textContent === '{state}'",
                           timeout=60_000)


def at_rest(sil: LiveSil) -> bool:
    row = sil.truth.last
    return row is not None and abs(row["vx"]) < 0.01 and abs(row["omega"]) < 0.01


def row_here(sil: LiveSil, length_m: float, name: str) -> bytes:
    """A straight path file from where the machine stands, the way it faces."""
    here = sil.truth.last
    assert here is not None
    g = load_config(sil.config).gnss
    return straight_path(length_m, start=(here["e"], here["n"]), heading_rad=here["heading"],
                         name=name, origin=GeoOrigin(g.origin_lat_deg, g.origin_lon_deg,
                                                     g.origin_alt_m))


def mission_here(sil: LiveSil, name: str) -> bytes:
    """A small mission (path file version 2) from where the machine stands, the way it
    faces: a 2 m transit, an 8 m lane (mow), a half circle of radius 2 m to the left (turn)
    and a 10 m lane back (mow)."""
    here = sil.truth.last
    assert here is not None
    m = mission_path("u")
    h, e, n = here["heading"], here["e"], here["n"]
    first, *rest = m.segments
    segments = (PathSegment("transit", False, "forward", 0.5, 0, 10),
                dataclasses.replace(first, start=10), *rest)
    kinds = tuple(g.kind for g in segments for _ in range(g.end - g.start))
    g = load_config(sil.config).gnss
    return dump_path(dataclasses.replace(
        m, x=e + math.cos(h) * m.x - math.sin(h) * m.y,
        y=n + math.sin(h) * m.x + math.cos(h) * m.y,
        heading=np.angle(np.exp(1j * (m.heading + h))), kind=(*kinds, kinds[-1]),
        segments=segments, planner={"name": "web-test"}, path_id=name,
        origin=GeoOrigin(g.origin_lat_deg, g.origin_lon_deg, g.origin_alt_m)))


def upload_and_select(page: Any, sil: LiveSil) -> str:
    """Upload the Paths page's chosen file, selected; wait until mowerd has it active."""
    page.check("#upload-select")
    page.click("#upload-submit")
    page.wait_for_function("document.getElementById('upload-result').textContent"
                           ".startsWith('uploaded')")
    path_id = (page.text_content("#upload-result") or "").split()[1]
    wait_until("the new path active", lambda: sil.status()["active_path_id"] == path_id)
    return path_id


def start_from_control_page(page: Any, web: WebProcess) -> None:
    page.goto(web.url + "/control")
    page.wait_for_function("document.getElementById('state').textContent !== '…'")
    page.click("#cmd-start")
    page.wait_for_selector("#confirm-start[open]")
    page.click("#confirm-ok")
    page.wait_for_function("document.getElementById('command-result').textContent !== ''")


# ----------------------------------------------------------------------------- logins


def test_a_wrong_password_is_refused(browser: Any, web: WebProcess) -> None:
    p = browser.new_page()  # under the app's CSP: only selectors, no evaluated strings
    p.goto(web.url + "/login")
    p.fill("input[name=username]", "op")
    p.fill("input[name=password]", "not-the-password")
    p.click("#login-submit")
    p.wait_for_selector("#login-error")
    assert "wrong user name or password" in (p.text_content("#login-error") or "")
    assert p.url.endswith("/login?error=wrong+user+name+or+password")
    assert p.context.cookies() and not any(c["name"] == "mowerd_session"
                                           for c in p.context.cookies())
    p.fill("input[name=username]", "op")
    p.fill("input[name=password]", USERS["op"][1])
    p.click("#login-submit")
    p.wait_for_selector("#link:text('live')")  # scripts and the WebSocket run under the CSP
    p.close()


def test_state_changing_requests_need_the_csrf_token(web: WebProcess, sil: LiveSil) -> None:
    client = HttpClient(web.url)
    assert client.login("op", USERS["op"][1]) == 200  # redirected to /map
    before = sil.status()["state"]
    status, body = client.request("POST", "/api/command/start")
    assert status == 403 and "CSRF" in body
    status, body = client.request("POST", "/api/command/stop",
                                  headers={"X-CSRF-Token": "forged"})
    assert status == 403 and "CSRF" in body
    assert sil.status()["state"] == before
    status, body = client.request("POST", "/api/command/stop",
                                  headers={"X-CSRF-Token": client.csrf()})
    assert status == 200 and json.loads(body)["state"] == before  # the daemon's answer
    headers = client.headers("/map")
    assert "frame-ancestors 'none'" in headers["content-security-policy"]
    assert headers["x-content-type-options"] == "nosniff"
    anonymous = HttpClient(web.url)
    status, _ = anonymous.request("POST", "/login", {"username": "op",
                                                     "password": USERS["op"][1]})
    assert status == 403  # a login without its form's token
    assert anonymous.request("GET", "/api/status")[0] == 401


def test_a_viewer_may_stop_but_not_start(web: WebProcess) -> None:
    viewer = HttpClient(web.url)
    assert viewer.login("viewer", USERS["viewer"][1]) == 200
    token = {"X-CSRF-Token": viewer.csrf()}
    status, body = viewer.request("POST", "/api/command/start", headers=token)
    assert status == 403 and "read-only" in body
    status, body = viewer.request("POST", "/api/command/stop", headers=token)
    assert status == 200 and "state" in json.loads(body)  # carried to mowerd


def test_one_poller_serves_every_websocket_and_refuses_strangers(web: WebProcess) -> None:
    """Five clients see the same snapshots (one sequence): the polls do not multiply."""
    from websockets.exceptions import InvalidStatus
    from websockets.sync.client import connect

    client = HttpClient(web.url)
    assert client.login("viewer", USERS["viewer"][1]) == 200
    cookie = "; ".join(f"{c.name}={c.value}" for c in client.jar)
    url = web.url.replace("http", "ws") + "/ws"
    with contextlib.ExitStack() as stack:
        sockets = [stack.enter_context(connect(url, additional_headers={
            "Cookie": cookie, "Origin": web.url})) for _ in range(5)]
        firsts = [json.loads(ws.recv(timeout=30)) for ws in sockets]
        assert all(m["type"] == "trail" for m in firsts)
        seqs = [[json.loads(ws.recv(timeout=30))["seq"] for _ in range(10)] for ws in sockets]
    for run in seqs:
        assert run == sorted(set(run))  # increasing, no repeats
    start, end = max(run[0] for run in seqs), min(run[-1] for run in seqs)
    assert start < end  # the clients' sequences overlap: one poller's snapshots
    for stranger in ({"Cookie": cookie, "Origin": "http://evil.example"}, {}):
        with pytest.raises((InvalidStatus, ConnectionError, OSError)), \
                connect(url, additional_headers=stranger) as ws:
            ws.recv(timeout=10)


# ----------------------------------------------------------------------------- driving


def test_the_map_shows_the_machine_follow_and_stop_stops_it(
        page: Any, web: WebProcess, sil: LiveSil) -> None:
    start_from_control_page(page, web)
    assert "start" in (page.text_content("#command-result") or "")
    page.goto(web.url + "/map")
    wait_state(page, "FOLLOWING")
    page.wait_for_function("document.getElementById('map').dataset.poseE")
    start = page.evaluate("[document.getElementById('map').dataset.poseE,"
                          " document.getElementById('map').dataset.poseN].map(Number)")
    page.wait_for_function(f"Math.hypot(document.getElementById('map').dataset.poseE - "
                           f"{start[0]}, document.getElementById('map').dataset.poseN - "
                           f"{start[1]}) > 3", timeout=90_000)
    truth = sil.truth.last or {}
    assert math.hypot(truth["e"] - start[0], truth["n"] - start[1]) > 2.0  # the plant moved
    page.click("#stop")
    wait_state(page, "IDLE")
    wait_until("the machine at rest", lambda: at_rest(sil))
    assert sil.status()["state"] == "IDLE"


def test_a_bad_upload_shows_the_reason_and_a_good_one_starts(
        page: Any, web: WebProcess, sil: LiveSil, tmp_path: Path) -> None:
    page.goto(web.url + "/paths")
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "mowerd-path", "version": 99}')
    page.set_input_files("#upload-file", str(bad))
    page.click("#upload-submit")
    page.wait_for_function("document.getElementById('upload-result').textContent !== ''")
    result = page.text_content("#upload-result") or ""
    assert result.startswith("refused: not a valid path file:") and "version" in result

    good = tmp_path / "row.json"
    good.write_bytes(row_here(sil, 8.0, "web-row"))
    page.set_input_files("#upload-file", str(good))
    page.click("#upload-check")
    page.wait_for_function("document.getElementById('upload-result').textContent"
                           ".startsWith('valid')")
    upload_and_select(page, sil)
    start_from_control_page(page, web)
    wait_state(page, "FOLLOWING")
    page.click("#stop")
    wait_state(page, "IDLE")
    wait_until("the machine at rest", lambda: at_rest(sil))


def test_the_status_page_shows_a_fault_in_words(
        page: Any, web: WebProcess, sil: LiveSil, shots: Path, tmp_path: Path) -> None:
    import base64

    row = row_here(sil, 10.0, "fault-row")
    assert sil.ask(cmd="upload", data_b64=base64.b64encode(row).decode(), select=True)["ok"]
    assert sil.ask(cmd="start")["ok"]
    wait_until("following", lambda: sil.status()["state"] == "FOLLOWING")
    sil.plant("fault feedback-loss 1.5")
    page.goto(web.url + "/status")
    wait_state(page, "FAULT")
    page.wait_for_function("document.getElementById('s-fault').textContent.includes('TRACK_FB')")
    fault = page.text_content("#s-fault") or ""
    assert "older than" in fault and "reset" in fault
    assert "TRACK_FB" in (page.text_content("#alerts") or "")
    page.screenshot(path=str(shots / "web-status-fault.png"), full_page=True)
    wait_until("the machine at rest", lambda: at_rest(sil))
    wait_until("the fault's cause gone", lambda: not sil.status()["active_conditions"])
    page.goto(web.url + "/control")
    page.click("#cmd-reset")
    wait_state(page, "IDLE")


def test_the_runs_page_lists_the_runs_with_report_and_downloads(
        page: Any, web: WebProcess, sil: LiveSil, shots: Path) -> None:
    page.goto(web.url + "/runs")
    page.wait_for_selector("#runs-table tbody tr td a")
    rows = page.query_selector_all("#runs-table tbody tr")
    assert len(rows) >= 3  # the three runs above
    oldest = page.query_selector_all("#runs-table tbody tr td a")[-1]  # the orchard run
    run_id = oldest.text_content()
    oldest.click()
    page.wait_for_selector("#run-detail img[alt=path]", timeout=120_000)
    page.wait_for_function("[...document.querySelectorAll('#run-detail img')]"
                           ".every((i) => i.complete && i.naturalWidth > 0)")
    csv = page.request.get(f"{web.url}/api/runs/{run_id}/export/track.csv")
    assert csv.ok and csv.text().startswith("run_id,t_s,e_m,n_m")
    assert len(csv.text().splitlines()) > 2
    page.screenshot(path=str(shots / "web-runs.png"), full_page=True)


def test_stop_is_on_every_page(page: Any, web: WebProcess) -> None:
    for name in ("map", "status", "control", "paths", "runs"):
        page.goto(f"{web.url}/{name}")
        assert page.is_visible("#stop") and page.is_enabled("#stop")


def test_the_map_marks_reverse_and_pivot_segments(page: Any, web: WebProcess) -> None:
    """The SIL's config allows neither (vehicle.reverse_turns, pivot_turns): the map is
    handed the geometry the web app would send for such missions."""
    page.goto(web.url + "/map")
    page.wait_for_function("map.ctx && map.fitted")
    for turn, drawn in (("cusp", {"mow": 1, "reverse": 1}),
                        ("pivot", {"mow": 2, "pivot": 1})):
        doc = geometry.path_json(dump_path(mission_path(turn)))
        # drawn and read in one script: a live update between the two would redraw the map
        segments, rgb = page.evaluate(
            f"map.path = {json.dumps(doc)}; map.cx = 5; map.cy = -3; map.scale = 40; "
            "map.draw(); [document.getElementById('map').dataset.segments, "
            "Array.from(map.ctx.getImageData(Math.round(map.X(10) + 8), "
            "Math.round(map.Y(0)), 1, 1).data.slice(0, 3))]")
        assert json.loads(segments) == drawn
    # the pivot's ring, 8 px around its point (10, 0)
    assert rgb[0] > 200 and rgb[1] < 140 and rgb[2] > 80, rgb


def test_the_map_shows_a_mission_s_segments_and_the_mown_area_grows(
        browser: Any, page: Any, web: WebProcess, sil: LiveSil, shots: Path,
        tmp_path: Path) -> None:
    mission = tmp_path / "mission.json"
    mission.write_bytes(mission_here(sil, "web-mission"))
    doc = json.loads(mission.read_bytes())
    page.goto(web.url + "/paths")
    page.set_input_files("#upload-file", str(mission))
    path_id = upload_and_select(page, sil)
    start_from_control_page(page, web)
    page.goto(web.url + "/map")
    page.wait_for_function("document.getElementById('map').dataset.segments")
    drawn = json.loads(page.evaluate("document.getElementById('map').dataset.segments"))
    assert drawn == {"transit": 1, "mow": 2, "turn": 1}
    # the mission in view, 25 px a metre (the deck 30 px wide)
    centre = float(np.mean(doc["points"]["x"])), float(np.mean(doc["points"]["y"]))
    page.evaluate(f"map.cx = {centre[0]}; map.cy = {centre[1]}; map.scale = 25; map.draw()")
    wait_state(page, "FOLLOWING")
    chords = "Number(document.getElementById('map').dataset.mownChords)"
    page.wait_for_function(f"{chords} > 5", timeout=90_000)
    before = page.evaluate(f"[{chords}, map.swath.pixels()]")
    assert before[1] > 0
    page.wait_for_function(f"{chords} > {before[0]} && map.swath.pixels() > {before[1]}",
                           timeout=60_000)  # the mown area grows while the deck runs
    late = log_in(browser, web)  # a page opened now gets the mown trail so far at once
    late.wait_for_function(f"mown.path === '{path_id}'")  # the socket's first message
    assert late.evaluate("mown.points.length") > before[0]
    late.close()
    # on into the second lane: a new deck run after the turn (deck off)
    page.wait_for_function("mown.points.some((p, i) => i > 0 && !p[2]) && "
                           f"{chords} > 60", timeout=120_000)
    length, area = page.evaluate("""[mown.points.reduce((sum, p, i) => sum + (p[2] ?
        Math.hypot(p[0] - mown.points[i - 1][0], p[1] - mown.points[i - 1][1]) : 0), 0),
        map.swath.pixels() / map.scale ** 2]""")
    width = load_config(sil.config).vehicle.deck_width_m
    assert 0.8 < area / (length * width) < 1.25  # the deck's width swept along the trail
    page.screenshot(path=str(shots / "web-map.png"))
    page.click("#stop")
    wait_state(page, "IDLE")
    wait_until("the machine at rest", lambda: at_rest(sil))


def test_the_status_page_and_the_map_show_the_live_coverage(
        page: Any, web: WebProcess, sil: LiveSil, tmp_path: Path) -> None:
    """A coverage mission (one lane from here, its field around it): the coverage process's
    figures on the status page and the map, with their age."""
    here = sil.truth.last
    assert here is not None
    h, e, n = here["heading"], here["e"], here["n"]
    g = load_config(sil.config).gnss
    origin = GeoOrigin(g.origin_lat_deg, g.origin_lon_deg, g.origin_alt_m)
    lane = shapely.LineString([(e, n), (e + 12 * math.cos(h), n + 12 * math.sin(h))])
    field = tmp_path / "lane.geojson"
    field.write_bytes(dump_boundary(lane.buffer(4.0, cap_style="flat"), origin, "lane"))
    s = np.linspace(0.0, 12.0, 49)
    planner = {"name": "coverage", "deck_width_m": 1.2, "overlap_m": 0.1, "reach_m": 0.75,
               "min_turn_radius_m": 2.0, "margin_m": 0.2,
               "field": {"source": str(field), "sha256": load_field(field).sha256}}
    mission = tmp_path / "lane.json"
    mission.write_bytes(dump_path(ReferencePath(
        e + s * math.cos(h), n + s * math.sin(h), np.full(49, h), np.zeros(49), s.copy(),
        np.full(49, 0.5), ("mow",) * 49, origin, planner, "web-coverage",
        (PathSegment("mow", True, "forward", 0.5, 0, 48),))))
    page.goto(web.url + "/paths")
    page.set_input_files("#upload-file", str(mission))
    upload_and_select(page, sil)
    start_from_control_page(page, web)
    page.goto(web.url + "/status")
    page.wait_for_function(r"/coverage [1-9][\d.]* % of \d+ m², [\d.]+ m² mown, overlap "
                           r"[\d.]+ %, [\d.]+ s old/.test(document.getElementById("
                           "'s-coverage').textContent)", timeout=90_000)
    page.goto(web.url + "/map")
    page.wait_for_function("document.getElementById('coverage-text').textContent"
                           ".startsWith('coverage ')", timeout=30_000)
    page.click("#stop")
    wait_state(page, "IDLE")
    wait_until("the machine at rest", lambda: at_rest(sil))

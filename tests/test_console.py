"""The teaching console in a real browser (Playwright driving Debian's chromium) and over HTTP.

The person is played by the test: it knows the simulated building (where the hall, the door and the
buttons are) the way a person in front of the console sees them, and clicks, drags and confirms
through the page only. The robot side learns everything from the page's answers and its own sensors.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import pytest

CHROMIUM = Path("/usr/bin/chromium")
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
ROOT = Path(__file__).resolve().parents[1]
SPEED = 15.0  # simulated seconds per second: the whole task in well under a minute


def _need_browser():
    """Playwright and Debian's chromium; missing ones fail under VISNAV_REQUIRE_DATA=1 (CI), else skip."""
    why = None
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        why = "the Python package playwright is not installed (pip install -e '.[dev]')"
    if why is None and not CHROMIUM.exists():
        why = f"{CHROMIUM} is missing (apt-get install -y chromium; `make test` does it as root)"
    if why is not None:
        if os.environ.get("VISNAV_REQUIRE_DATA") == "1":
            pytest.fail(why)
        pytest.skip(why)


@pytest.fixture(scope="module")
def browser():
    _need_browser()
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw, tempfile.TemporaryDirectory(prefix="visnav-chromium-") as profile:
        context = pw.chromium.launch_persistent_context(
            profile,
            executable_path=str(CHROMIUM),
            headless=True,
            args=CHROMIUM_ARGS,
            viewport={"width": 1680, "height": 1250},
        )
        yield context
        context.close()


class InProcessServer:
    """A console served from a thread of this process (the test can see the simulation's truth)."""

    def __init__(self, db: Path, *, world: str = "small", strategy: str = "lazy", speed: float = SPEED):
        from visnav.console.session import ConsoleSession

        self.session = ConsoleSession(world=world, db=db, strategy=strategy, seed=0, speed=speed)
        self.stop = threading.Event()
        self.url: str | None = None
        got = threading.Event()

        def on_url(url: str) -> None:
            self.url = url
            got.set()

        from visnav.console.server import serve

        self.thread = threading.Thread(
            target=serve,
            args=(self.session,),
            kwargs={"port": 0, "on_url": on_url, "stop": self.stop},
            daemon=True,
        )
        self.thread.start()
        assert got.wait(30), "the console server did not start"
        self.base = self.url.split("/?")[0]
        self.token = self.url.split("token=")[1]

    def close(self) -> None:
        self.stop.set()
        self.thread.join(10)


def start_subprocess_server(db: Path, out: Path, *, world: str = "small", speed: float = SPEED):
    """`visnav teach serve` as a user starts it; returns the process and the URL it printed."""
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "visnav",
            "teach",
            "serve",
            "--world",
            world,
            "--db",
            str(db),
            "--port",
            "0",
            "--speed",
            str(speed),
            "--out",
            str(out),
            "--overwrite",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    url = proc.stdout.readline().strip()
    assert url.startswith("http://127.0.0.1:") and "token=" in url, proc.stderr.read() if not url else url
    return proc, url


def wait_for(page, predicate_js: str, timeout_s: float = 60.0, what: str = ""):
    page.wait_for_function(predicate_js, timeout=timeout_s * 1000)


def question(page) -> dict | None:
    return page.evaluate("() => window.visnav.state() && window.visnav.state().question")


def wait_question(page, widget: str, piece: str | None = None, timeout_s: float = 90.0) -> dict:
    cond = (
        f"window.visnav && window.visnav.state() && window.visnav.state().question && "
        f"window.visnav.state().question.widget === '{widget}'"
    )
    if piece:
        cond += f" && window.visnav.state().question.piece === '{piece}'"
    cond += " && document.getElementById('question').dataset.question == window.visnav.state().question.id"
    page.wait_for_function(f"() => {cond}", timeout=timeout_s * 1000)
    return question(page)


def draw_route(page, points_xy) -> None:
    """Press, drag through the points and release on the map, then send the route."""
    px = [
        page.evaluate("([x, y]) => window.visnav.mapToPx(x, y)", [float(x), float(y)]) for x, y in points_xy
    ]
    page.mouse.move(*px[0])
    page.mouse.down()
    for a, b in zip(px[:-1], px[1:], strict=True):
        page.mouse.move(*b, steps=max(int(np.hypot(b[0] - a[0], b[1] - a[1]) / 8), 1))
    page.mouse.up()
    page.click("#send-route")


def click_map(page, x: float, y: float) -> None:
    px = page.evaluate("([x, y]) => window.visnav.mapToPx(x, y)", [float(x), float(y)])
    page.mouse.click(*px)


def walking_line(building, floor: int, reverse: bool = False) -> np.ndarray:
    """The person's walking line on a floor (world frame = the robot's map frame at the start)."""
    from visnav.pipelines.elevator_world import _centreline_E

    line = building.to_world(_centreline_E(building.floors[floor - 1]))
    return line[::-1] if reverse else line


def button_pixel(session, name: str) -> tuple[float, float] | None:
    """Where the person sees the button in the console's current camera image (None: not in it)."""
    sim = session.world.sim
    view, shown, boxes = sim.render_view(session.pan_yaw_rad, noise=False)
    for bt, box in zip(shown, boxes, strict=True):
        if bt.name == name:
            u, v = (box[0] + box[2]) / 2, (box[1] + box[3]) / 2
            if 0 <= u < view.camera.width_px and 0 <= v < view.camera.height_px:
                return float(u), float(v)
    return None


def point_at_button(page, session, name: str) -> None:
    """Pan the camera (the page's arrows) until the button is in the image, then click on it."""
    for _ in range(24):
        uv = button_pixel(session, name)
        if uv is not None:
            frame_yaw = page.evaluate("() => window.visnav.state().front_yaw")
            if abs(frame_yaw - session.pan_yaw_rad) < 1e-6:
                page.mouse.click(*page.evaluate("([u, v]) => window.visnav.camToPx(u, v)", list(uv)))
                return
            time.sleep(0.1)
            continue
        version = page.evaluate("() => window.visnav.state().version")
        page.click("#pan-left")
        page.wait_for_function(f"() => window.visnav.state().version > {version}", timeout=10_000)
    raise AssertionError(f"{name} never came into the camera image")


def confirm_shown_button(page, session, want: str) -> bool:
    """Look at the candidate box: 'Yes' if it is the wanted button, else click the right one."""
    from visnav.eval.detection import box_iou

    q = question(page)
    shown, boxes = session.world.sim.last_view
    box = np.asarray(q["payload"]["box_px"], dtype=float)
    iou = box_iou(box[None, :], boxes)[0] if len(boxes) else np.zeros(0)
    k = int(np.argmax(iou)) if iou.size else -1
    if k >= 0 and iou[k] >= 0.3 and shown[k].name == want:
        page.click("#confirm-yes")
        return True
    page.click("#confirm-no")
    return False


# ------------------------------------------------------------------------------------------ the task
def test_the_whole_elevator_task_taught_through_the_page(browser, tmp_path):
    """Lazy teaching in the small building through the page only: draw the route to the hall on the map,
    click the door on the map, click the call button on the camera image, confirm the robot's detection,
    click the floor-2 button inside the car, confirm, draw the route on floor 2; the robot reaches the
    goal on floor 2. A second run from the page asks nothing. The screenshot and the question-to-robot
    times come from this test."""
    server = InProcessServer(tmp_path / "k.sqlite")
    s, b = server.session, server.session.world.building
    page = browser.new_page()
    try:
        page.goto(server.url)
        q = wait_question(page, "guide", "route_to_hall")
        assert "walk ahead" in q["prompt"]
        line = walking_line(b, 1)
        draw_route(page, [s.world.sim.pose[:2], *line[1:]])
        wait_question(page, "point", "elevator_f1")
        door = b.to_world(np.array([[0.0, 0.0]]))[0]
        click_map(page, *door)
        wait_question(page, "point", "call_button_f1")
        call = next(bt.name for bt in b.hall_buttons(1) if bt.name.startswith("call_up"))
        point_at_button(page, s, call)
        for _ in range(4):
            wait_question(page, "confirm", "call_button_f1")
            if confirm_shown_button(page, s, call):
                break
        q = wait_question(page, "point", "panel_button_f2", timeout_s=120)
        shot = tmp_path / "console_mid_task.png"
        page.screenshot(path=str(shot))
        point_at_button(page, s, "car_2")
        for _ in range(4):
            wait_question(page, "confirm", "panel_button_f2")
            if confirm_shown_button(page, s, "car_2"):
                break
        wait_question(page, "guide", "route_to_goal", timeout_s=150)
        assert page.evaluate("() => window.visnav.state().robot.floor") == 2  # it got off at floor 2
        here = s.world.sim.pose[:2]
        line2 = walking_line(b, 2, reverse=True)
        draw_route(page, [here, *line2[1:]])
        page.wait_for_function("() => document.body.dataset.phase === 'done'", timeout=150_000)
        st = page.evaluate("() => window.visnav.state()")
        assert st["goal"]["reached"] and st["goal"]["floor"] == 2, st["message"]
        assert page.inner_text("#phase") == "done"
        assert "reached the goal" in page.inner_text("#message")
        tree = page.evaluate("() => window.visnav.state().tree")
        assert all(n["state"] == "done" for n in tree if n["kind"] == "primitive"), tree
        net = {n["name"]: n["status"] for n in st["network"]["nodes"]}
        for piece in ("route_to_hall", "elevator_f1", "call_button_f1", "panel_button_f2", "route_to_goal"):
            assert net[piece] == "known", net
        # the knowledge store panel lists every taught piece with its provenance
        page.wait_for_selector("#store tr[data-piece='route_to_goal']")
        row = page.inner_text("#store tr[data-piece='call_button_f1']")
        assert "pointing+image_search+confirmation" in row and "the person at the console" in row
        # a second run: everything is known, nothing is asked
        page.select_option("#strategy", "lazy")
        page.click("#restart")
        page.wait_for_function("() => window.visnav.state().run.startsWith('run 2')", timeout=30_000)
        page.wait_for_function("() => document.body.dataset.phase === 'done'", timeout=150_000)
        assert question(page) is None and "0 question(s) asked" in page.inner_text("#message")
        lat = page.evaluate(
            "async () => (await fetch('/api/latency', {headers: {'X-Visnav-Token': "
            "document.querySelector('meta[name=visnav-token]').content}})).json()"
        )
    finally:
        page.close()
        server.close()
    assert lat["system"]["n"] >= 6
    assert shot.stat().st_size < 300_000
    figures = {k: v for k, v in lat.items() if k != "rows"}
    print("question-to-robot latency [ms]:", json.dumps(figures))
    keep = os.environ.get("VISNAV_CONSOLE_FIGURES")
    if keep:  # `VISNAV_CONSOLE_FIGURES=docs/img pytest ...` refreshes the README's screenshot and figures
        Path(keep).mkdir(parents=True, exist_ok=True)
        (Path(keep) / "console_mid_task.png").write_bytes(shot.read_bytes())
        (Path(keep) / "console_latency.json").write_text(json.dumps(figures, indent=2) + "\n")


def test_a_restarted_server_resumes_and_asks_only_what_is_missing(browser, tmp_path):
    """Kill `visnav teach serve` mid-task (after the route and the elevator, while it asks for the call
    button) and start it again on the same --db: the page knows the two taught pieces and asks for the
    call button next, not the route."""
    from visnav.sim.building import small_building

    b = small_building()
    db = tmp_path / "k.sqlite"
    proc, url = start_subprocess_server(db, tmp_path / "run1")
    page = browser.new_page()
    try:
        page.goto(url)
        wait_question(page, "guide", "route_to_hall")
        start = b.start_pose_world(1)[:2]
        draw_route(page, [start, *walking_line(b, 1)[1:]])
        wait_question(page, "point", "elevator_f1")
        click_map(page, *b.to_world(np.array([[0.0, 0.0]]))[0])
        wait_question(page, "point", "call_button_f1")
    finally:
        proc.kill()  # no clean shutdown: what was taught must already be in the store
        proc.wait(10)
    proc2, url2 = start_subprocess_server(db, tmp_path / "run2")
    try:
        page.goto(url2)
        q = wait_question(page, "point", "call_button_f1")
        assert q["piece"] == "call_button_f1"
        net = {n["name"]: n["status"] for n in page.evaluate("() => window.visnav.state().network.nodes")}
        assert net["route_to_hall"] == "known" and net["elevator_f1"] == "known"
        assert net["call_button_f1"] == "asking" and net["route_to_goal"] == "missing"
        page.wait_for_selector("#store tr[data-piece='elevator_f1']", timeout=60_000)
        assert page.locator("#store tr[data-piece='route_to_hall']").count() == 1
        st = page.evaluate("() => window.visnav.state()")
        plan = next(e["text"] for e in st["transcript"] if e["text"].startswith("task take_elevator"))
        assert "3 piece(s) to teach (call_button_f1, panel_button_f2, route_to_goal)" in plan
        # the store panel: export a bundle, forget a piece, import the bundle back
        with page.expect_download() as dl:
            page.click("#export")
        bundle_path = tmp_path / "bundle.json"
        dl.value.save_as(bundle_path)
        bundle = json.loads(bundle_path.read_text())
        assert {p["name"] for p in bundle["pieces"]} == {"route_to_hall", "elevator_f1"}
        page.click("#forget-route_to_hall")
        status_is = "() => window.visnav.state().network.nodes.find(n => n.name === 'route_to_hall').status"
        page.wait_for_function(f"{status_is} === 'missing'", timeout=60_000)
        page.wait_for_selector("#store tr[data-piece='route_to_hall']", state="detached", timeout=60_000)
        page.set_input_files("#import", str(bundle_path))
        page.wait_for_selector("#store tr[data-piece='route_to_hall']", timeout=60_000)
        assert "imported" in page.inner_text("#store tr[data-piece='route_to_hall']")
        page.wait_for_function(f"{status_is} === 'known'", timeout=60_000)
    finally:
        page.close()
        proc2.terminate()
        proc2.wait(10)
    assert json.loads((tmp_path / "run2" / "run.json").read_text())["status"] in ("complete", "interrupted")


# ------------------------------------------------------------------------------- security, 4xx, tabs
@pytest.fixture(scope="module")
def idle_server(tmp_path_factory):
    """A console waiting for its first answer (the route): for the token and the 4xx checks."""
    _need_browser()
    server = InProcessServer(tmp_path_factory.mktemp("console") / "k.sqlite", speed=20.0)
    yield server
    server.close()


def test_every_request_needs_the_token_and_state_changes_need_the_header(idle_server):
    import httpx

    base, token = idle_server.base, idle_server.token
    with httpx.Client(timeout=10) as c:
        assert c.get(base + "/").status_code == 401
        assert c.get(base + "/?token=wrong").status_code == 403
        assert c.get(base + "/api/state").status_code == 401
        assert c.get(base + "/static/console.js").status_code == 401
        assert c.get(base + "/api/bundle?token=nope").status_code == 403
        r = c.get(base + f"/?token={token}")
        assert r.status_code == 200 and "visnav teaching console" in r.text
        assert (
            "httponly" in r.headers["set-cookie"].lower()
            and "samesite=strict" in r.headers["set-cookie"].lower()
        )
        assert c.get(base + "/api/state").status_code == 200  # the cookie now
        # a POST with the cookie alone (what a foreign page's form could send) is refused
        r = c.post(base + "/api/restart", json={"strategy": "lazy"})
        assert r.status_code == 401 and "X-Visnav-Token" in r.json()["error"]
        h = {"X-Visnav-Token": token}
        assert c.post(base + "/api/restart", json={}, headers={"X-Visnav-Token": "wrong"}).status_code == 403
        r = c.post(base + "/api/pan", json={"delta_deg": 5}, headers={**h, "Origin": "http://evil.example"})
        assert r.status_code == 403 and "cross-origin" in r.json()["error"]
        r = c.post(base + "/api/pan", content="delta_deg=5", headers={**h, "Content-Type": "text/plain"})
        assert r.status_code == 415
        assert c.get(base + f"/api/answer?token={token}").status_code == 405  # no GET side effects
        r = c.get(base + f"/api/state?token={token}", headers={"Host": "evil.example:80"})
        assert r.status_code == 403 and "host" in r.json()["error"]


@pytest.mark.parametrize(
    "body, status, reason",
    [
        ({"id": 1, "mode": "route", "path_xy_m": [[0, 0]]}, 400, "list of 2-"),
        ({"id": 1, "mode": "route", "path_xy_m": [[0, 0], [0.1, 0]]}, 400, "shorter than 0.5 m"),
        ({"id": 1, "mode": "route", "path_xy_m": [[0, 0], ["a", 1]]}, 400, "must be a number"),
        ({"id": 1, "mode": "fly"}, 400, "'mode' must be"),
        ({"id": 999, "mode": "keyboard"}, 409, "is not the one waiting"),
        ([1, 2, 3], 400, "JSON object"),
    ],
)
def test_malformed_answers_are_4xx_with_a_reason_and_change_nothing(idle_server, body, status, reason):
    import httpx

    s = idle_server.session
    deadline = time.time() + 30
    while (s.question is None or s.question.query.piece != "route_to_hall") and time.time() < deadline:
        time.sleep(0.1)
    before = s.store_rows()
    r = httpx.post(idle_server.base + "/api/answer", json=body, headers={"X-Visnav-Token": idle_server.token})
    assert r.status_code == status and reason in r.json()["error"], r.text
    assert "\n" not in r.json()["error"]
    assert s.store_rows() == before and s.question is not None and s.question.answer is None
    for path, bad in (
        ("/api/pan", {"delta_deg": "x"}),
        ("/api/walk", {"dx": 5, "dy": 0}),
        ("/api/restart", {"strategy": "greedy"}),
        ("/api/forget", {"name": "nothing"}),
        ("/api/import", {"format": "something else"}),
    ):
        r = httpx.post(idle_server.base + path, json=bad, headers={"X-Visnav-Token": idle_server.token})
        assert 400 <= r.status_code < 500, (path, r.status_code, r.text)


def test_the_page_shows_a_rejected_answer_in_one_line(browser, idle_server):
    page = browser.new_page()
    try:
        page.goto(idle_server.url)
        wait_question(page, "guide", "route_to_hall")
        r = page.evaluate(
            """async () => {
                const t = document.querySelector('meta[name=visnav-token]').content;
                const q = window.visnav.state().question;
                const res = await fetch('/api/answer', {method: 'POST', headers: {'Content-Type':
                    'application/json', 'X-Visnav-Token': t}, body: JSON.stringify({id: q.id, mode: 'route',
                    path_xy_m: [[0, 0], [1e9, 0]]})});
                return [res.status, (await res.json()).error];
            }"""
        )
        assert r[0] == 400 and "leaves the map" in r[1]
        # through the widget: a route drawn shorter than 0.5 m is refused, and the page says why
        x, y = idle_server.session.world.sim.pose[:2]
        draw_route(page, [(x, y), (x + 0.1, y), (x + 0.2, y)])
        page.wait_for_selector("#error:not([hidden])")
        assert "shorter than 0.5 m" in page.inner_text("#error")
        assert "\n" not in page.inner_text("#error").strip()
        assert question(page)["piece"] == "route_to_hall"  # still waiting: nothing reached the robot
    finally:
        page.close()


def test_two_tabs_see_one_question_and_the_second_answer_is_refused(browser, tmp_path):
    """Two tabs show the same question; tab A answers it (walking the guide with the keyboard), tab B's
    late answer to it is a 409, and both tabs see the guide move under tab A's arrow keys."""
    server = InProcessServer(tmp_path / "k.sqlite", speed=1.0)  # keyboard walking is done in real time
    a, b = browser.new_page(), browser.new_page()
    try:
        a.goto(server.url)
        b.goto(server.url)
        qa, qb = wait_question(a, "guide"), wait_question(b, "guide")
        assert qa["id"] == qb["id"] and qa["piece"] == "route_to_hall"
        a.click("#walk-keyboard")
        b.wait_for_function(
            f"() => !window.visnav.state().question || window.visnav.state().question.id !== {qb['id']}"
        )
        r = b.evaluate(
            f"""async () => {{
                const t = document.querySelector('meta[name=visnav-token]').content;
                const res = await fetch('/api/answer', {{method: 'POST', headers: {{'Content-Type':
                    'application/json', 'X-Visnav-Token': t}}, body: JSON.stringify({{id: {qb["id"]},
                    mode: 'keyboard'}})}});
                return [res.status, (await res.json()).error];
            }}"""
        )
        assert r[0] == 409, r
        assert any(
            w in r[1] for w in ("already been answered", "not the one waiting", "no question is waiting")
        )
        b.wait_for_function("() => window.visnav.state().person !== null", timeout=60_000)
        a.wait_for_function("() => window.visnav.keyboardGuide()", timeout=60_000)
        p0 = b.evaluate("() => window.visnav.state().person")
        for _ in range(3):
            a.keyboard.press("ArrowUp")  # the map's +y
            time.sleep(0.2)
        b.wait_for_function(
            f"() => {{ const p = window.visnav.state().person; return p !== null && p[1] > {p0[1] + 0.5}; }}",
            timeout=60_000,
        )
        p1 = b.evaluate("() => window.visnav.state().person")
        assert abs(p1[0] - p0[0]) < 0.05
    finally:
        a.close()
        b.close()
        server.close()


def test_live_updates_arrive_at_least_five_times_a_second_while_the_robot_moves(browser, tmp_path):
    """While the robot follows the guide, the page receives >= 5 frames per second of wall time."""
    server = InProcessServer(tmp_path / "k.sqlite", speed=1.0)
    page = browser.new_page()
    try:
        page.goto(server.url)
        wait_question(page, "guide", "route_to_hall")
        b = server.session.world.building
        draw_route(page, [server.session.world.sim.pose[:2], *walking_line(b, 1)[1:]])
        page.wait_for_function("() => window.visnav.state().person !== null", timeout=60_000)
        n0, t0 = page.evaluate("() => window.visnav.frames()"), time.monotonic()
        p0 = page.evaluate("() => window.visnav.state().robot.pose")
        time.sleep(5.0)
        n1, t1 = page.evaluate("() => window.visnav.frames()"), time.monotonic()
        p1 = page.evaluate("() => window.visnav.state().robot.pose")
    finally:
        page.close()
        server.close()
    assert np.hypot(p1[0] - p0[0], p1[1] - p0[1]) > 0.2  # it moved
    assert (n1 - n0) / (t1 - t0) >= 5.0

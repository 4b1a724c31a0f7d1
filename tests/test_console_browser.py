"""teledelay console in a real browser: Playwright driving a headless Chromium.

One console process and one browser for the module; the tests run in order and each
starts its own session. They skip, with the reason, only where no browser can be had
(no Playwright, no Chromium); with ``TELEDELAY_REQUIRE_BROWSER=1`` (as CI sets it) a
missing browser is a failure.
"""

import json
import math
import os
import pathlib
import shutil
import subprocess
import sys
import time
import urllib.error
import urllib.request

import numpy as np
import pytest

# one worker runs them all, in order (with pytest-xdist's --dist loadgroup, as the
# README's test command gives it): they share the module's console and browser, and two
# live sessions at once would load the stations
pytestmark = pytest.mark.xdist_group("browser")

WALL = 0.14  # m: paper-fig3's environment.wall_x
FIGURE = pathlib.Path(__file__).resolve().parents[1] / "docs" / "figures" / "console.png"


def _browser_or_skip():
    why = None
    try:
        from playwright.sync_api import sync_playwright  # noqa: F401
    except ImportError:
        why = "Playwright is not installed (pip install playwright)"
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if why is None and chromium is None:
        why = "no Chromium on this machine (apt-get install chromium)"
    if why is not None:
        if os.environ.get("TELEDELAY_REQUIRE_BROWSER") == "1":
            pytest.fail(f"the browser tests need a browser here: {why}")
        pytest.skip(why)
    try:
        import aiohttp  # noqa: F401
    except ImportError:
        pytest.fail("the console extra (aiohttp) is not installed")
    return chromium


# these tests are about the page, not about real time: on a CI machine under load (the
# suite's other worker compiling, Chromium drawing) a station can stall for more than the
# default live.max_lateness (0.1 s), which ends its session as an overrun; a 2 s bound
# lets such a stall pass (the watchdog still holds the arm through it)
STALLS = ("--set", "live.max_lateness=2")


@pytest.fixture(scope="module")
def console(tmp_path_factory):
    chromium = _browser_or_skip()
    out = tmp_path_factory.mktemp("console") / "sessions"
    proc = subprocess.Popen([sys.executable, "-m", "teledelay.cli", "console", "paper-fig3",
                             "--port", "0", "--out", str(out), "--duration", "120",
                             *STALLS],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    first = proc.stdout.readline().strip()
    assert first.startswith("console: http://127.0.0.1:"), first + proc.stderr.read()
    url = first.split(" ", 1)[1]
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=chromium, headless=True,
                                     args=["--no-sandbox"])
        page = browser.new_page(viewport={"width": 1180, "height": 900})
        page.goto(url)
        page.wait_for_function("window.teledelay && window.teledelay.connected", timeout=30000)
        yield {"url": url, "page": page, "out": out, "proc": proc, "browser": browser}
        browser.close()
    proc.terminate()
    proc.wait(timeout=60)


@pytest.fixture(autouse=True)
def _stopped_after(request):
    """Whatever a test leaves running (a failed one), stopped before the next."""
    yield
    if "console" in request.fixturenames:
        try:
            request.getfixturevalue("console")["page"].evaluate("window.teledelay.stop()")
        except Exception:  # the page is gone: nothing runs there
            pass


def _state(page):
    return page.evaluate("window.teledelay.state")


def _start(page, reset=True, timeout=90.0):
    # from the scenario's own values: a test never inherits another's settings (the
    # console keeps a good value for the next session, and tests share a console)
    if reset:
        assert page.evaluate("window.teledelay.reset()") is None
    assert page.evaluate("window.teledelay.start()") is None
    # the stations load, align their clocks and stream their first samples
    page.wait_for_function("window.teledelay.state && window.teledelay.state.k > 50",
                           timeout=timeout * 1e3)


def _stop(page):
    assert page.evaluate("window.teledelay.stop()") is None


def _stream_from(page, t, seconds=1.0):
    """The states streamed over ``seconds`` of the page's clock once the session has
    reached ``t`` (s of the loop), every 50 ms."""
    _wait_time(page, t)
    seen = []
    until = time.monotonic() + seconds
    while time.monotonic() < until:
        seen.append(_state(page))
        time.sleep(0.05)
    return seen


def _drag(page, view, frm, to, steps=40, seconds=1.0):
    """Press at task point ``frm`` in ``view`` ("top", "side"), move to ``to`` in
    ``steps`` over ``seconds``, let go; then wait until the stream shows the hand at
    ``to`` (within a pixel of the view), and return that state."""
    a = page.evaluate(f"window.teledelay.toScreen({frm}, '{view}')")
    b = page.evaluate(f"window.teledelay.toScreen({to}, '{view}')")
    page.mouse.move(*a)
    page.mouse.down()
    for i in range(1, steps + 1):
        page.mouse.move(a[0] + (b[0] - a[0]) * i / steps, a[1] + (b[1] - a[1]) * i / steps)
        time.sleep(seconds / steps)
    page.mouse.up()
    axes = "xyz"[:len(to)]
    near = " && ".join(f"Math.abs(s.{c}h - ({v})) < 2e-3" for c, v in zip(axes, to)
                       if not (view == "top" and c == "z") and not (view == "side" and c == "y"))
    page.wait_for_function(f"(() => {{ const s = window.teledelay.state; return s && {near}; }})()",
                           timeout=10000)
    return page.evaluate("window.teledelay.state")


def _wait_time(page, t, timeout=120):
    until = time.monotonic() + timeout
    while time.monotonic() < until:
        s = _state(page)
        if s is not None and s["t"] >= t:
            return s
        time.sleep(0.1)
    raise AssertionError(f"the session did not reach t = {t} s")


def test_a_request_without_the_token_gets_403_and_a_foreign_origin_is_refused(console):
    base, token = console["url"].split("/?token=")
    for path in ("/", "/api/sessions", "/static/app.js", "/ws"):
        with pytest.raises(urllib.error.HTTPError) as err:
            urllib.request.urlopen(base + path, timeout=10)
        assert err.value.code == 403, path
    with pytest.raises(urllib.error.HTTPError) as err:
        # a wrong token: the last character changed (to another one: a token may end
        # in any character of its alphabet)
        urllib.request.urlopen(base + "/?token=" + token[:-1] + ("y" if token[-1] != "y"
                                                                   else "z"), timeout=10)
    assert err.value.code == 403
    assert urllib.request.urlopen(console["url"], timeout=10).status == 200

    import asyncio

    import aiohttp

    async def connect(origin):
        async with aiohttp.ClientSession() as s:
            try:
                async with s.ws_connect(base.replace("http", "ws") + "/ws?token=" + token,
                                        origin=origin) as ws:
                    return (await ws.receive_json())["type"]
            except aiohttp.WSServerHandshakeError as exc:
                return exc.status

    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(1) as pool:  # (Playwright's own loop runs in this thread)
        assert pool.submit(asyncio.run, connect("http://evil.example")).result() == 403
        assert pool.submit(asyncio.run, connect(base)).result() == "hello"


def test_the_keyboard_moves_the_hand(console):
    page = console["page"]
    _start(page)
    page.focus("#view")
    before = _state(page)["xh"]
    for _ in range(5):
        page.keyboard.press("ArrowRight")
    page.wait_for_function(f"window.teledelay.state.xh > {before} + 0.0099", timeout=10000)
    s = _state(page)
    assert s["xh"] == pytest.approx(before + 0.010, abs=1e-9) and s["yh"] == 0.0
    page.keyboard.press("ArrowUp")
    page.wait_for_function("window.teledelay.state.yh > 0.0019", timeout=10000)
    _stop(page)


def test_a_gamepad_stick_moves_the_hand_and_its_rumble_follows_the_force(console):
    # no device here: the browser's Gamepad API answered by a scripted pad, its left
    # stick pushed right, its vibration actuator recording what it is asked
    page = console["page"]
    _start(page)
    before = _state(page)["xh"]
    page.evaluate("""() => {
        window.__rumble = [];
        const pad = { axes: [1.0, 0.0, 0.0, 0.0], buttons: [],
                      vibrationActuator: { playEffect: (kind, p) => {
                          const s = window.teledelay.state;  // what the page shows now
                          window.__rumble.push([kind, p.strongMagnitude,
                                                Math.hypot(s.fmx || 0, s.fmy || 0,
                                                           s.fmz || 0)]);
                          return Promise.resolve("complete"); } } };
        navigator.getGamepads = () => [pad];
        window.__pad = pad;
    }""")
    page.wait_for_function(f"window.teledelay.state.xh > {before} + 0.02", timeout=20000)
    page.evaluate("() => { window.__pad.axes[0] = 0.0; }")  # let go of the stick
    rumble = page.evaluate("window.__rumble")
    assert rumble and all(kind == "dual-rumble" and 0.0 <= m <= 1.0 for kind, m, _ in rumble)
    # each rumble is |f_m| of the sample shown when it was asked (full at 2 N); before,
    # the last rumble was compared with |f_mx| read later, which moved under load
    for _, m, fm in rumble:
        assert m == pytest.approx(min(1.0, fm / 2.0), abs=1e-12), (m, fm)
    assert max(fm for *_, fm in rumble) > 0.0  # the push was felt
    _stop(page)


def test_a_bad_value_is_refused_in_the_page_and_the_loop_runs_on(console):
    page = console["page"]
    _start(page)
    k0 = _state(page)["k"]
    error = page.evaluate("window.teledelay.set('delay.forward', -1)")
    assert error.startswith("delay.forward: ") and "\n" not in error
    assert page.inner_text("#error") == error
    assert page.evaluate("window.teledelay.error") == error
    page.wait_for_function(f"window.teledelay.state.k > {k0} + 500", timeout=20000)
    assert _state(page)["delay_forward"] == pytest.approx(0.4)  # untouched
    # a good value takes effect at the next session: the packets' age follows it
    assert page.evaluate("window.teledelay.set('delay.forward', 0.2)") is None
    assert page.evaluate("window.teledelay.error") is None
    _stop(page)
    _start(page, reset=False)
    s = _wait_time(page, 1.0)
    assert s["delay_forward"] == pytest.approx(0.2) and s["delay_backward"] == pytest.approx(0.4)
    _stop(page)
    assert page.evaluate("window.teledelay.set('delay.forward', 0.4)") is None


def test_a_drag_to_the_wall_presses_the_slave_on_it_and_the_session_replays(console):
    page = console["page"]
    _start(page)
    # drag the hand from the master's tip to 3 cm beyond the wall over about 2 s, and hold
    pressed = _drag(page, "top", [0, 0], [0.17, 0], steps=60, seconds=2.0)
    assert pressed["xh"] == pytest.approx(0.17, abs=2e-3)
    # settled: in `run` of the same press as a step at t = 0, f_m is 1.4 % from f_e
    # 16 s after it and 0.5 % 20 s after it (the adaptive estimate converging); a
    # second of the stream 20 s after the drag
    for s in _stream_from(page, pressed["t"] + 20.0):
        assert abs(s["xs"] - WALL) < 5e-3, s["xs"]
        assert s["fex"] > 0.05 and abs(s["fmx"] - s["fex"]) <= 0.05 * s["fex"], (s["fmx"],
                                                                                 s["fex"])
    FIGURE.parent.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(FIGURE), full_page=True)
    _stop(page)
    sessions = sorted(p for p in console["out"].iterdir() if p.name.startswith("session-"))
    folder = sessions[-1]
    for name in ("trace.csv", "metrics.json", "scenario.toml", "loop.json", "operator.csv"):
        assert (folder / name).is_file(), name
    # teledelay run of the session replays it: the slave's trace
    replay = folder.parent / "replay"
    done = subprocess.run([sys.executable, "-m", "teledelay.cli", "run",
                           str(folder / "scenario.toml"), "--out", str(replay)],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    live = np.genfromtxt(folder / "trace.csv", delimiter=",", names=True)
    sim = np.genfromtxt(replay / "trace.csv", delimiter=",", names=True)
    assert live.size == sim.size
    rms_xs = math.sqrt(np.mean((live["xs"] - sim["xs"]) ** 2))
    rms_fe = math.sqrt(np.mean((live["fex"] - sim["fex"]) ** 2))
    # exact when every packet came before its emulated delay was over; a packet late on
    # a loaded machine is the live loop's own tolerance (tests/test_live.py)
    assert rms_xs < 1e-3 and rms_fe < 0.05, (rms_xs, rms_fe)
    loop = json.loads((folder / "loop.json").read_text())
    assert loop["vs_simulation"]["rms_xs"] == pytest.approx(rms_xs, abs=1e-12)


TABLE = -0.1  # m: panda-table's plane, z = -wall_x along the normal -z


def test_in_space_both_views_drag_the_hand_and_the_slave_holds_on_the_table(console, tmp_path):
    proc = subprocess.Popen([sys.executable, "-m", "teledelay.cli", "console", "panda-table",
                             "--port", "0", "--out", str(tmp_path / "sessions"),
                             "--duration", "60", *STALLS],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    page = None
    try:
        first = proc.stdout.readline().strip()
        assert first.startswith("console: http://127.0.0.1:"), first + proc.stderr.read()
        page = console["browser"].new_page(viewport={"width": 1180, "height": 1100})
        page.goto(first.split(" ", 1)[1])
        page.wait_for_function("window.teledelay && window.teledelay.connected",
                               timeout=30000)
        # on a fresh machine the Panda's stations compile their kernels first (minutes
        # on two cores, beside the other worker's compiles)
        _start(page, timeout=900.0)
        assert page.evaluate("!document.getElementById('side').hidden")  # top and side
        s = _state(page)
        assert len(s["arm_master"][0]) == 3 and "zh" in s
        # the keys: the arrows in the side view's plane (x, z), PageUp along y
        page.focus("#view")
        page.keyboard.press("PageUp")
        page.wait_for_function("window.teledelay.state.yh > 0.0019", timeout=10000)
        page.keyboard.press("PageDown")
        page.wait_for_function("window.teledelay.state.yh < 1e-9", timeout=10000)
        # zoom both views in about the start pose (the wheel over the side view)
        box = page.locator("#side").bounding_box()
        page.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
        far = page.evaluate("window.teledelay.toScreen([0.05, 0, 0], 'side')")[0]
        near = page.evaluate("window.teledelay.toScreen([0, 0, 0], 'side')")[0]
        page.mouse.wheel(0, -2000)
        page.wait_for_timeout(200)
        zoomed = (page.evaluate("window.teledelay.toScreen([0.05, 0, 0], 'side')")[0]
                  - page.evaluate("window.teledelay.toScreen([0, 0, 0], 'side')")[0])
        assert zoomed > 5 * (far - near) > 0, (zoomed, far - near)

        # the top view moves x and y, never z
        s = _drag(page, "top", [0, 0, 0], [0.01, 0.01, 0])
        assert s["xh"] == pytest.approx(0.01, abs=1e-3)
        assert s["yh"] == pytest.approx(0.01, abs=1e-3) and s["zh"] == 0.0
        s = _drag(page, "top", [0.01, 0.01, 0], [0, 0, 0])
        assert abs(s["xh"]) < 1e-3 and abs(s["yh"]) < 1e-3 and s["zh"] == 0.0
        y_kept = s["yh"]
        # the side view moves x and z, never y: down to 2 cm below the table, and hold
        s = _drag(page, "side", [0, 0, 0], [0, 0, TABLE - 0.02], seconds=2.0)
        assert s["zh"] == pytest.approx(TABLE - 0.02, abs=1e-3) and s["yh"] == y_kept
        # in `run` of the same press as a step at t = 0, f_m is within 2 % of f_e 12 s
        # after it, the adaptive estimate converged: 16 s after the drag here
        for s in _stream_from(page, s["t"] + 16.0):
            # pressed on the table (0.1 N of the hand's spring over 30 N/m: 3 mm into it)
            assert abs(s["zs"] - TABLE) < 5e-3, s["zs"]
            assert s["fez"] < -0.05 and abs(s["fmz"] - s["fez"]) <= 0.05 * abs(s["fez"]), (
                s["fmz"], s["fez"])
        _stop(page)
    finally:
        if page is not None:
            page.close()
        proc.terminate()
        proc.wait(timeout=60)

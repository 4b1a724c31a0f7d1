"""teledelay console's server without a browser: refusals, the token, the host, settings."""

import subprocess
import sys
import urllib.error
import urllib.request

import pytest

pytest.importorskip("aiohttp", reason="the console extra (aiohttp) is not installed")

from teledelay.console.server import CONTROLS, Console  # noqa: E402


def _cli(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "teledelay.cli", "console", *args],
                          capture_output=True, text=True, timeout=timeout)


@pytest.mark.parametrize("args, said", [
    (["--port", "70000"], "--port: 70000 is not a port"),
    (["--duration", "-3"], "--duration"),
    (["--set", "delay.forward=-1"], "delay.forward: must be >= 0"),
    (["paper-fig9"], "unknown scenario"),
])
def test_bad_input_is_refused_in_one_line_before_anything_serves(tmp_path, args, said):
    done = _cli(*args, "--out", str(tmp_path / "s"))
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2 and len(lines) == 1 and said in lines[0], done.stderr
    assert not done.stdout and not (tmp_path / "s").exists()


def test_a_port_in_use_is_refused_in_one_line(tmp_path):
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        done = _cli("--port", str(s.getsockname()[1]), "--out", str(tmp_path / "s"))
    assert done.returncode == 2 and "--port: cannot listen on 127.0.0.1:" in done.stderr


def test_the_page_may_set_its_controls_only_each_checked_by_the_schema(tmp_path):
    console = Console("paper-fig3", None, [], tmp_path, 60.0)
    assert console.set("slave.urdf", "/etc/passwd").startswith("slave.urdf: not a setting")
    assert console.set("operator.file", "x.csv").startswith("operator.file: not a setting")
    assert console.set("environment.ke", -1.0).startswith("environment.ke: must be >= 0")
    assert console.set("controller", "nope").startswith("controller")
    before = console.values()
    assert console.set("delay.forward", 0.25) is None
    assert console.values() == dict(before, **{"delay.forward": 0.25})
    assert console.set("delay.jitter", 0.01) is None  # the jitter model, with its jitter
    assert console.scenario["delay"]["model"] == "jitter"
    assert console.set("controller", "pd-damping") is None
    assert console.values()["controller"] == "pd-damping"
    console.reset()
    assert console.values() == before
    assert {k for k, _, _ in CONTROLS} == set(before)


@pytest.fixture
def served(tmp_path):
    proc = subprocess.Popen([sys.executable, "-m", "teledelay.cli", "console", "--port", "0",
                             "--out", str(tmp_path / "s")], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    first = proc.stdout.readline().strip()
    yield first
    proc.terminate()
    proc.wait(timeout=60)


def test_the_first_line_is_the_url_and_every_request_needs_its_token(served):
    assert served.startswith("console: http://127.0.0.1:") and "/?token=" in served
    url = served.split(" ", 1)[1]
    base, token = url.split("/?token=")
    assert len(token) >= 32
    with pytest.raises(urllib.error.HTTPError) as err:
        urllib.request.urlopen(base + "/api/sessions", timeout=10)
    assert err.value.code == 403
    page = urllib.request.urlopen(url, timeout=10)
    cookie = page.headers["Set-Cookie"]
    assert "HttpOnly" in cookie and "SameSite=Strict" in cookie and token in cookie
    # the cookie stands for the token
    port = base.rsplit(":", 1)[1]
    assert cookie.startswith(f"teledelay-token-{port}=")  # a name of this console's own
    req = urllib.request.Request(base + "/api/sessions", headers={
        "Cookie": f"teledelay-token-{port}={token}"})
    assert urllib.request.urlopen(req, timeout=10).read() == b"[]"
    req = urllib.request.Request(base + "/api/sessions", headers={
        "Cookie": f"teledelay-token-1{port}={token}"})  # another console's name
    with pytest.raises(urllib.error.HTTPError) as err:
        urllib.request.urlopen(req, timeout=10)
    assert err.value.code == 403
    # a page of another name that resolves to this machine (DNS rebinding) is refused
    req = urllib.request.Request(url, headers={"Host": "evil.example:80"})
    with pytest.raises(urllib.error.HTTPError) as err:
        urllib.request.urlopen(req, timeout=10)
    assert err.value.code == 403
    # no file outside the page's own
    with pytest.raises(urllib.error.HTTPError) as err:
        urllib.request.urlopen(base + "/static/../server.py?token=" + token, timeout=10)
    assert err.value.code in (403, 404)


def test_the_persons_position_is_checked_before_it_reaches_the_station(tmp_path):
    from types import SimpleNamespace

    console = Console("paper-fig3", None, [], tmp_path, 60.0)
    assert console.hand([0.1, 0.0]) is None and console.pending_hand is None  # no session
    console.session_views = console.views()
    console.session = SimpleNamespace(scenario=console.scenario)
    console.status = "running"
    assert console.hand([0.05, 0.01]) is None and console.pending_hand == [0.05, 0.01]
    console.pending_hand = None
    for bad in ([0.1], [0.1, float("nan")], [True, 0.0], "0.1,0", None, [10 ** 400, 0]):
        assert console.hand(bad).startswith("x_h: expected 2 finite numbers"), bad
    far = console.hand([0.5, 0.0])
    assert far.startswith("x_h: the hand reference asks for") and "\n" not in far
    assert console.pending_hand is None  # nothing refused goes on


def test_a_chains_position_is_bounded_by_its_links(tmp_path):
    from types import SimpleNamespace

    console = Console("planar-3link", None, [], tmp_path, 60.0)
    console.session_views = console.views()
    console.session = SimpleNamespace(scenario=console.scenario)
    console.status = "running"
    assert console.hand([0.05, 0.0]) is None
    far = console.hand([1.5, 0.0])
    assert far.startswith("x_h: [1.5, 0.0] m from the start is") and "links" in far


@pytest.mark.parametrize("out, said", [("", "--out: empty"), ("afile/sub", "--out: cannot make")])
def test_a_bad_out_is_refused_in_one_line(tmp_path, out, said, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "afile").write_text("x")
    done = _cli("--port", "0", "--out", out)
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2 and len(lines) == 1 and said in lines[0], done.stderr
    assert not done.stdout


def test_malformed_messages_get_a_one_line_refusal(tmp_path):
    import asyncio
    import json

    from teledelay.console.server import _handle

    console = Console("paper-fig3", None, [], tmp_path, 60.0)
    client = type("C", (), {"refused": None})()
    cases = ["nope", "[1, 2]", '{"op": 3}', '{"x": 1}', "[" * 5000 + "]" * 5000,
             '{"op": "set", "key": ["a"], "value": 1, "id": 1}',
             '{"op": "set", "key": {"a": 1}, "value": 1}',
             '{"op": "set", "key": "delay.forward", "value": 1' + "0" * 400 + "}",
             '{"op": "fly"}']
    for text in cases:
        reply = asyncio.run(_handle(console, client, text))
        assert reply["type"] == "reply" and isinstance(reply["error"], str), text[:40]
        assert "\n" not in reply["error"]
        json.dumps(reply, allow_nan=False)  # valid JSON for the page
    # an id that is not a plain whole number is not echoed (NaN is not JSON)
    reply = asyncio.run(_handle(console, client, '{"op": "set", "key": "delay.forward", '
                                                 '"value": 0.3, "id": NaN}'))
    assert reply == {"type": "reply", "id": None, "error": None}


def test_a_page_that_does_not_read_loses_states_then_its_connection_not_the_others():
    import asyncio

    from teledelay.console.server import Client

    class Stuck:
        closed = False

        async def send_str(self, text):
            await asyncio.sleep(3600)  # never goes out

        async def close(self, code=None):
            self.closed = True

    async def scenario():
        client = Client(Stuck())
        for k in range(Client.QUEUE + 10):  # states beyond the queue: dropped
            client.send({"type": "state", "k": k}, droppable=True)
        await asyncio.sleep(0)  # the writer takes one, and is stuck sending it
        for k in range(5):
            client.send({"type": "state", "k": k}, droppable=True)
        assert client.queue.full() and not client.task.done()
        client.send({"type": "reply"})  # a reply with no room: the page is dropped
        await asyncio.sleep(0.01)
        return client.task.done()

    assert asyncio.run(scenario())


def _ws_session(url, actions, timeout=120):
    """Run ``actions(ws)`` (a coroutine function) against the console at ``url``."""
    import asyncio

    import aiohttp

    base, token = url.split("/?token=")

    async def go():
        async with aiohttp.ClientSession() as s:
            async with s.ws_connect(base.replace("http", "ws") + "/ws?token=" + token,
                                    origin=base) as ws:
                return await asyncio.wait_for(actions(ws), timeout)

    return asyncio.run(go())


async def _until(ws, test):
    while True:
        msg = await ws.receive_json()
        if test(msg):
            return msg


def test_a_killed_station_ends_the_session_at_once_and_the_console_stays_up(served, tmp_path):
    import os
    import signal

    url = served.split(" ", 1)[1]

    async def actions(ws):
        await ws.send_json({"op": "start", "id": 1})
        await _until(ws, lambda m: m.get("type") == "state")
        # a second start while it runs, and one while it stops, are refused
        await ws.send_json({"op": "start", "id": 2})
        assert (await _until(ws, lambda m: m.get("id") == 2))["error"].startswith(
            "a session runs already")
        pids = [int(p) for p in os.listdir("/proc") if p.isdigit() and
                b"station\x00slave" in _cmdline(p) and str(tmp_path).encode() in _cmdline(p)]
        assert len(pids) == 1
        os.kill(pids[0], signal.SIGKILL)
        said = await _until(ws, lambda m: m.get("type") == "status" and m["status"] == "idle")
        assert said["message"]
        # and the console still serves: a new session streams
        await ws.send_json({"op": "start", "id": 3})
        assert (await _until(ws, lambda m: m.get("id") == 3))["error"] is None
        await _until(ws, lambda m: m.get("type") == "state")
        await ws.send_json({"op": "stop", "id": 4})
        await _until(ws, lambda m: m.get("id") == 4)
        return said["message"]

    message = _ws_session(url, actions)
    assert "recorded nothing" in message or "in part" in message or "written" in message
    # the master was stopped with its slave, not left to run its 300 s: counted by the
    # samples it recorded, not by the clock
    import json

    first = sorted((tmp_path / "s").glob("session-*"))[0]
    master = json.loads((first / "stations" / "master" / "loop.json").read_text())
    assert master["status"] == "interrupted"
    assert master["master"]["samples"] < 300_000


def _cmdline(pid):
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as fh:
            return fh.read()
    except OSError:
        return b""


def test_sigterm_of_the_console_writes_the_session_and_leaves_no_station(tmp_path):
    out = tmp_path / "s"
    proc = subprocess.Popen([sys.executable, "-m", "teledelay.cli", "console", "--port", "0",
                             "--out", str(out)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    url = proc.stdout.readline().strip().split(" ", 1)[1]
    try:
        _sigterm_case(url, out, proc)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def _sigterm_case(url, out, proc):
    import os
    import signal

    import aiohttp

    async def actions(ws):
        await ws.send_json({"op": "start", "id": 1})
        for _ in range(60):  # a second of samples
            await _until(ws, lambda m: m.get("type") == "state")
        # a burst of positions: the station gets the newest at most every few ms
        for i in range(1500):
            await ws.send_json({"op": "hand", "x": [0.01 * (i % 7) / 7, 0.0]})
        for _ in range(25):
            await _until(ws, lambda m: m.get("type") == "state")
        # a page that sends more than a page ever does is let go
        for i in range(2 * 2000):
            await ws.send_json({"op": "hand", "x": [0.0, 0.0]})
        closed = await ws.receive()
        while closed.type == aiohttp.WSMsgType.TEXT:
            closed = await ws.receive()
        assert closed.type in (aiohttp.WSMsgType.CLOSE, aiohttp.WSMsgType.CLOSED,
                               aiohttp.WSMsgType.CLOSING)

    _ws_session(url, actions)
    stations = [p for p in os.listdir("/proc") if p.isdigit() and
                str(out).encode() in _cmdline(p) and b"station\x00" in _cmdline(p)]
    assert len(stations) == 2
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=90) == 0
    # the console waited for its stations (and reaped them) before it exited
    assert not [p for p in stations if os.path.exists(f"/proc/{p}") and
                b"zombie" not in open(f"/proc/{p}/status", "rb").read().lower()]
    folder = next(out.glob("session-*"))
    for name in ("trace.csv", "metrics.json", "scenario.toml", "loop.json", "operator.csv"):
        assert (folder / name).is_file(), name
    import json

    hand = json.loads((folder / "stations" / "master" / "loop.json").read_text())["hand"]
    samples = json.loads((folder / "metrics.json").read_text())["samples"]
    assert hand["received"] <= samples // 4  # coalesced: 1500 sent at once, a few taken


def test_nothing_starts_or_changes_while_a_session_is_stopped_and_written(tmp_path):
    console = Console("paper-fig3", None, [], tmp_path, 60.0)
    console.status = "stopping"
    said = "the last session is being stopped and written"
    assert console.start().startswith(said)
    assert console.set("delay.forward", 0.2).startswith(said)
    assert console.values()["delay.forward"] == 0.4

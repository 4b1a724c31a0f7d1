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
    req = urllib.request.Request(base + "/api/sessions", headers={
        "Cookie": f"teledelay-token={token}"})
    assert urllib.request.urlopen(req, timeout=10).read() == b"[]"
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
    console = Console("paper-fig3", None, [], tmp_path, 60.0)
    assert console.hand([0.1, 0.0]) is None  # no session: nothing to move

    class Recorder:
        def __init__(self):
            self.sent = []

        def hand(self, x):
            self.sent.append(list(x))

    console.session = Recorder()
    assert console.hand([0.05, 0.01]) is None
    for bad in ([0.1], [0.1, float("nan")], [True, 0.0], "0.1,0", None):
        assert console.hand(bad).startswith("x_h: expected 2 finite numbers")
    far = console.hand([0.5, 0.0])
    assert far.startswith("x_h: the hand reference asks for") and "\n" not in far
    assert console.session.sent == [[0.05, 0.01]]

"""The console's web server: the page, its WebSocket, the sessions (aiohttp).

Security, as a local notebook server does it: the server binds 127.0.0.1 unless told
otherwise; every request, HTTP or WebSocket, must carry the random token printed in the
console's URL, as ``?token=`` or as the cookie the page's first load sets (HttpOnly,
SameSite=Strict: no other site's page sends it); on loopback the ``Host`` header must
name this server (a page of another site that rebinds a name to 127.0.0.1 is refused);
and a WebSocket whose ``Origin`` is not this server's own is refused. Nothing the page
sends names a file: sessions are folders the server names under ``--out``, and the
page's settings are a fixed set of scenario keys (:data:`CONTROLS`), each validated by
the scenario schema before it is kept.

The WebSocket (JSON messages):

- from the page: ``{"op": "hand", "x": [x, y(, z)]}``, ``{"op": "start"|"stop"|"reset",
  "id": n}``, ``{"op": "set", "key": K, "value": V, "id": n}``;
- to the page: ``{"type": "hello", ...}`` (the view's geometry, the settings, the
  sessions), ``{"type": "state", "state": {...}}`` at :data:`STREAM_RATE`,
  ``{"type": "reply", "id": n, "error": null | line}``, ``{"type": "status", ...}``.
"""

import asyncio
import datetime
import hmac
import io
import json
import math
import pathlib
import secrets

import numpy as np
from aiohttp import WSMsgType, web

from ..keys import ScenarioError
from ..live.monitor import RATE as STREAM_RATE  # Hz: state messages to the page
from .session import SESSION_FILES, Session

__all__ = ["Console", "CONTROLS", "STREAM_RATE", "TOKEN_COOKIE", "make_app"]

TOKEN_COOKIE = "teledelay-token"
STATIC = pathlib.Path(__file__).resolve().parent / "static"
LOOPBACK = ("127.0.0.1", "localhost", "::1")

# the settings the page may change: (key, label, unit)
CONTROLS = (
    ("controller", "controller", ""),
    ("delay.forward", "forward delay", "s"),
    ("delay.backward", "backward delay", "s"),
    ("delay.jitter", "jitter", "s"),
    ("delay.loss", "loss", ""),
    ("uncertainty.mass_scale", "mass scale", ""),
    ("environment.ke", "wall stiffness", "N/m"),
    ("environment.be", "wall damping", "N s/m"),
    ("environment.wall_x", "wall position", "m"),
)


class Console:
    """The operator station: one scenario, its settings, at most one session at a time.

    Parameters
    ----------
    source : str, the scenario's built-in name or file
    controller : str or None
    overrides : list of ``"key=value"`` from ``--set``
    out : the folder sessions are written under
    duration : s, the longest a session runs (it stops by itself then)
    realtime : bool, the stations' loops under ``SCHED_FIFO`` where the system allows it
    """

    def __init__(self, source, controller, overrides, out, duration, realtime=False):
        from ..scenario import load_scenario

        self.source = source
        self.base_overrides = list(overrides)
        self.out = pathlib.Path(out)
        self.duration = float(duration)
        self.realtime = bool(realtime)
        self.settings = {}  # the page's settings, key -> value
        self.controller = controller
        self.scenario = load_scenario(source, controller=controller,
                                      overrides=self._overrides({}))
        self.session = None
        self.session_views = None
        self.pending_hand = None
        self.sent_k = None  # the sample last streamed
        self.wake = None  # the stream's event (set by a hand position)
        self.status = "idle"
        self.message = None
        self.clients = set()
        self.token = secrets.token_urlsafe(24)
        self._views = None

    # ------------------------------------------------------------------ settings

    def _overrides(self, settings):
        items = list(self.base_overrides) + [f"simulation.duration={self.duration!r}"]
        for key, value in settings.items():
            if key == "controller":
                continue
            if key == "delay.jitter":  # the jitter model carries jitter and loss
                items.append('delay.model="jitter"')
            items.append(f"{key}={json.dumps(value)}")
        if "delay.loss" in settings and "delay.jitter" not in settings:
            items.append('delay.model="jitter"')
        return items

    def _controller(self, settings):
        return settings.get("controller", self.controller)

    def set(self, key, value):
        """Keep a setting for the next session; returns None or the refusal's line."""
        from ..scenario import load_scenario

        if self.busy():
            return self.busy()
        if not isinstance(key, str) or key not in {k for k, _, _ in CONTROLS}:
            return (f"{str(key)[:40]}: not a setting of the console "
                    f"({', '.join(k for k, _, _ in CONTROLS)})")
        trial = dict(self.settings, **{key: value})
        try:
            scenario = load_scenario(self.source, controller=self._controller(trial),
                                     overrides=self._overrides(trial))
        except ScenarioError as exc:
            return str(exc)
        except (OverflowError, ValueError, TypeError, RecursionError):
            return f"{key}: {str(value)[:40]!r} is not a value of it"
        self.settings = trial
        self.scenario = scenario
        self._views = None  # the wall may have moved
        return None

    def reset(self):
        """Back to the scenario's own settings."""
        from ..scenario import load_scenario

        self.settings = {}
        self.scenario = load_scenario(self.source, controller=self.controller,
                                      overrides=self._overrides({}))
        self._views = None

    def values(self):
        """Every setting's value now (the scenario's where the page set none)."""
        sc = self.scenario
        out = {}
        for key, _, _ in CONTROLS:
            if key == "controller":
                out[key] = sc["controller"]["name"]
                continue
            section, name = key.split(".")
            out[key] = sc[section].get(name, 0.0)
        return out

    # ------------------------------------------------------------------ sessions

    def sessions(self):
        """The sessions under ``out``, newest first: name, samples, status, files."""
        found = []
        if self.out.is_dir():
            for folder in sorted(self.out.iterdir(), reverse=True):
                if not folder.is_dir() or not folder.name.startswith("session-"):
                    continue
                entry = {"name": folder.name,
                         "files": [f for f in SESSION_FILES if (folder / f).is_file()]}
                try:
                    m = json.loads((folder / "metrics.json").read_text())
                    entry.update(samples=m.get("samples"), status=m.get("status"),
                                 controller=m.get("controller"))
                except (OSError, ValueError):
                    pass
                found.append(entry)
        return found

    def busy(self):
        """The refusal while a session is stopped and written, else None."""
        if self.status == "stopping":
            return "the last session is being stopped and written: wait a moment"
        return None

    def start(self):
        """A session of the present settings; returns None or the refusal's line."""
        if self.busy():
            return self.busy()
        if self.session is not None:
            return "a session runs already: stop it first"
        stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S-%f")[:-3]
        folder = self.out / f"session-{stamp}"
        try:
            self.session = Session(self.scenario, self.source,
                                   self.scenario["controller"]["name"],
                                   self._overrides(self.settings), folder,
                                   realtime=self.realtime)
        except OSError as exc:
            return f"--out: cannot start a session in {folder} ({exc.strerror or exc})"
        self.session_views = _geometry(self.scenario)  # what the running session draws
        self.status = "starting"
        self.message = None
        return None

    def hand(self, x):
        """Pass the person's position on to the running session, once checked: ``l``
        finite numbers that both arms can reach; returns None or the refusal's line."""
        if self.session is None or self.status not in ("starting", "running"):
            return None
        geo = self.session_views
        l = geo["l"]
        try:
            ok = (isinstance(x, list) and len(x) == l and all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and
                math.isfinite(float(v)) for v in x))
        except OverflowError:
            ok = False
        if not ok:
            return f"x_h: expected {l} finite numbers (m from the start pose)"
        x = [float(v) for v in x]
        from ..scenario.arms import check_reach

        # the paper's arm: its workspace in closed form; any arm: the tip no farther from
        # its base than the links' lengths
        if all(self.session.scenario[s]["model"] == "two-link" for s in ("master", "slave")):
            try:
                check_reach(self.session.scenario, [tuple(x)], "x_h")
            except ScenarioError as exc:
                return str(exc)
        for side in ("master", "slave"):
            base, start, reach = geo["bases"][side]
            far = float(np.linalg.norm(np.asarray(start) + np.asarray(x) - np.asarray(base)))
            if not far <= reach:
                return (f"x_h: {[round(v, 6) for v in x]} m from the start is {far:.3g} m from "
                        f"the {side} arm's base, beyond its {reach:.3g} m of links")
        self.pending_hand = x  # the newest, passed on by the stream (at most one a sample)
        return None

    def stop_and_write(self):
        """Stop the session and write its folder (blocking: run it off the event loop,
        with :attr:`status` ``"stopping"`` meanwhile). Whatever goes wrong in writing is
        said in :attr:`message`, and the console goes back to idle."""
        session = self.session
        if session is None:
            self.status = "idle"
            return None
        folder = None
        try:
            session.stop()
            folder = session.finish(io.StringIO())
            self.message = (f"session written: {folder.name}" if folder is not None else
                            "the session recorded nothing (the stations' logs say why: "
                            f"{session.folder / 'stations'})")
        except Exception as exc:  # noqa: BLE001 (the console must stay up; said, kept)
            line = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            self.message = (f"the session was written in part ({line}); what the "
                            f"stations recorded is in {session.folder / 'stations'}")
        finally:
            self.session = None
            self.status = "idle"
        return folder

    # ------------------------------------------------------------------ the view

    def views(self):
        """The geometry the page draws: the running session's, else the next one's."""
        if self.session is not None:
            return self.session_views
        if self._views is None:
            self._views = _geometry(self.scenario)
        return self._views

    def state(self):
        """The newest sample with the arms' joint positions, or None."""
        if self.session is None:
            return None
        st = self.session.state()
        if st is None:
            return None
        st["arm_master"], st["arm_slave"] = _arm_points(self, st)
        st["session"] = self.session.folder.name
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                for k, v in st.items()}


def _geometry(scenario):
    from ..models.arm_setup import arm_setup
    from ..models.arms import make_arm_data
    from ..models.environment import normal_axis

    sim = scenario["simulation"]
    arms = {s: arm_setup(scenario[s], 1.0, sim["gravity"]) for s in ("master", "slave")}
    l = arms["master"].l
    env = scenario["environment"]
    found = normal_axis(env.get("normal")) if env["model"] == "wall" else None
    wall = None if found is None else {"axis": int(found[0]), "sign": float(found[1]),
                                       "at": float(found[1] * env["wall_x"])}
    bases = {}
    for side, arm in arms.items():  # (base, start tip, links' length) in the task's axes
        pts = _rest_points(arm)
        bases[side] = (pts[0, :l].tolist(), np.asarray(arm.x0)[:l].tolist(),
                       float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1))))
    data = {side: make_arm_data(arm.model) for side, arm in arms.items()}  # for _arm_points
    return {"l": l, "dt": float(sim["dt"]), "wall": wall, "reach": bases["master"][2],
            "arms": arms, "data": data, "bases": bases}


def _rest_points(arm):
    from ..models.arms import joint_positions, make_arm_data

    return np.asarray(joint_positions(arm.model, arm.q0, make_arm_data(arm.model)))


def _arm_points(console, st):
    """Each arm's joint positions from its joint angles in the state, as displacements
    from its start tip (the frame of the trace's positions)."""
    from ..models.arms import joint_positions

    geo = console.views()
    out = []
    for side, prefix in (("master", "qm"), ("slave", "qs")):
        arm = geo["arms"][side]
        q = np.array([st.get(f"{prefix}{i + 1}") or 0.0 for i in range(arm.n)])
        pts = np.asarray(joint_positions(arm.model, q, geo["data"][side]))[:, :geo["l"]]
        out.append((pts - np.asarray(arm.x0)[:geo["l"]]).round(6).tolist())
    return out


# --------------------------------------------------------------------------- the app

def _token_of(request, cookie):
    return request.query.get("token") or request.cookies.get(cookie) or ""


class Client:
    """One page's WebSocket, written by a task of its own from a bounded queue: a page
    that does not read loses its state messages and, its queue full, its connection;
    it never holds up the stream to the others."""

    QUEUE = 64  # messages waiting for one page at most
    SEND_TIMEOUT = 5.0  # s one message may take to go out before the page is dropped
    RATE = 2000  # messages a second a page may send (more: it is dropped)

    def __init__(self, ws):
        self.ws = ws
        self.queue = asyncio.Queue(self.QUEUE)
        self.refused = None  # the last hand refusal said to this page (said once)
        self.window = (0.0, 0)  # (start of the second, messages in it)
        self.task = asyncio.get_running_loop().create_task(self._write())

    def send(self, message, droppable=False):
        """Queue a message; a state message is dropped when the queue is full, anything
        else closes a page that does not read."""
        try:
            self.queue.put_nowait(json.dumps(message, allow_nan=False))
        except asyncio.QueueFull:
            if not droppable:
                self.task.cancel()

    def flooding(self, now):
        """Whether this page sent more than :attr:`RATE` messages in the present second."""
        start, count = self.window
        if now - start >= 1.0:
            self.window = (now, 1)
            return False
        self.window = (start, count + 1)
        return count + 1 > self.RATE

    async def _write(self):
        try:
            while True:
                text = await self.queue.get()
                await asyncio.wait_for(self.ws.send_str(text), self.SEND_TIMEOUT)
        except (asyncio.CancelledError, asyncio.TimeoutError, ConnectionError, RuntimeError):
            pass
        finally:
            if not self.ws.closed:
                asyncio.get_running_loop().create_task(self.ws.close(code=1008))


def make_app(console, host, port):
    """The aiohttp application of ``console`` served at ``host:port``."""
    loopback = host in LOOPBACK
    allowed_hosts = {f"{h}:{port}" for h in ("127.0.0.1", "localhost", "[::1]", host)}
    cookie = f"{TOKEN_COOKIE}-{port}"  # cookies ignore ports: one name per console

    @web.middleware
    async def guard(request, handler):
        if not hmac.compare_digest(_token_of(request, cookie).encode(), console.token.encode()):
            return web.Response(status=403, text="403: the console's token is required "
                                                 "(the URL it printed)\n")
        if loopback and request.host not in allowed_hosts:
            return web.Response(status=403, text=f"403: host {request.host!r} is not this "
                                                 "console's\n")
        return await handler(request)

    async def index(request):
        page = (STATIC / "index.html").read_text()
        response = web.Response(text=page, content_type="text/html")
        response.set_cookie(cookie, console.token, httponly=True, samesite="Strict", path="/")
        return response

    async def sessions(request):
        return web.json_response(console.sessions())

    async def socket(request):
        origin = request.headers.get("Origin")
        if origin != f"http://{request.host}":
            return web.Response(status=403, text=f"403: a WebSocket from origin {origin!r} "
                                                 "is refused\n")
        ws = web.WebSocketResponse(heartbeat=10.0, max_msg_size=MAX_MESSAGE)
        await ws.prepare(request)
        client = Client(ws)
        console.clients.add(client)
        try:
            client.send(_hello(console))
            async for msg in ws:
                if client.flooding(asyncio.get_running_loop().time()):
                    break  # (a page sends a few hundred a second at most)
                if msg.type != WSMsgType.TEXT:
                    client.send({"type": "reply", "id": None,
                                 "error": "the console takes JSON text messages only"})
                    continue
                reply = await _handle(console, client, msg.data)
                if reply is not None:
                    client.send(reply)
        finally:
            console.clients.discard(client)
            client.task.cancel()
        return ws

    app = web.Application(middlewares=[guard])
    app.router.add_get("/", index)
    app.router.add_get("/api/sessions", sessions)
    app.router.add_get("/ws", socket)
    app.router.add_static("/static/", STATIC, follow_symlinks=False)
    app.on_startup.append(lambda app: _background(app, console))
    app.on_cleanup.append(lambda app: _cleanup(app, console))
    return app


MAX_MESSAGE = 1 << 16  # bytes: a longer WebSocket message closes the connection (1009)
HAND_PERIOD = 0.005  # s: the master station is given a position at most this often


def _hello(console):
    geo = console.views()
    return {"type": "hello", "l": geo["l"], "dt": geo["dt"], "wall": geo["wall"],
            "reach": geo["reach"], "controls": [list(c) for c in CONTROLS],
            "values": console.values(), "sessions": console.sessions(),
            "status": console.status, "controllers": _controller_names()}


def _controller_names():
    from ..controllers import CONTROLLERS

    return list(CONTROLLERS)


async def _handle(console, client, text):
    """The answer to one message of a page (None for a hand position taken)."""
    try:
        msg = json.loads(text)
        op = msg["op"]
        if not isinstance(op, str):
            raise TypeError
    except (ValueError, KeyError, TypeError, RecursionError):
        return {"type": "reply", "id": None, "error": "not a message of the console: a JSON "
                                                      "object with an \"op\""}
    ident = msg.get("id")
    if isinstance(ident, bool) or not isinstance(ident, int) or abs(ident) > 2 ** 53:
        ident = None  # (only a plain whole number is echoed)
    if op == "hand":
        error = console.hand(msg.get("x"))
        if error is None and console.wake is not None:
            console.wake.set()
        if error is not None and error != client.refused:
            client.refused = error  # said once to this page, not at every event
            return {"type": "reply", "id": None, "error": error}
        if error is None:
            client.refused = None
        return None
    if op == "set":
        error = console.set(msg.get("key"), msg.get("value"))
        if error is None:
            _broadcast(console, {"type": "values", "values": console.values()})
        return {"type": "reply", "id": ident, "error": error}
    if op == "start":
        error = console.start()
        _broadcast_status(console)
        return {"type": "reply", "id": ident, "error": error}
    if op in ("stop", "reset"):
        if console.busy():
            return {"type": "reply", "id": ident, "error": console.busy()}
        if console.session is not None:
            await _stop(console)
        if op == "reset":
            console.reset()
            _broadcast(console, {"type": "values", "values": console.values()})
        _broadcast_status(console)
        return {"type": "reply", "id": ident, "error": None}
    return {"type": "reply", "id": ident,
            "error": f"{op[:40]!r}: not an operation of the console (hand, set, start, "
                     f"stop, reset)"}


async def _stop(console):
    """Stop and write the session off the event loop, saying so before and after."""
    console.status = "stopping"
    _broadcast_status(console)
    await asyncio.to_thread(console.stop_and_write)
    _broadcast_status(console)


def _broadcast(console, message, droppable=False):
    for client in list(console.clients):
        client.send(message, droppable)


def _broadcast_status(console):
    _broadcast(console, {"type": "status", "status": console.status,
                         "message": console.message,
                         "session": (console.session.folder.name
                                     if console.session is not None else None),
                         "sessions": console.sessions()})


async def _stream(console):
    """State to every page as each master sample comes (:data:`STREAM_RATE`, the
    stations' monitor rate), without waiting for a tick; the newest hand position to
    the master; a session whose station ended (its duration, a fault, a kill) is
    stopped, written and said."""
    loop = asyncio.get_running_loop()
    arrived = console.wake = asyncio.Event()  # a sample came, or a hand position
    watched = None
    flushed = 0.0
    while True:
        try:  # something new, or a look at the session's health every 0.2 s
            await asyncio.wait_for(arrived.wait(), 0.2)
        except asyncio.TimeoutError:
            pass
        arrived.clear()
        session = console.session
        if session is None or console.status == "stopping":
            continue
        if session is not watched:
            session.on_sample = lambda: loop.call_soon_threadsafe(arrived.set)
            watched = session
        if console.pending_hand is not None:  # the newest, at most one every 5 ms
            wait = flushed + HAND_PERIOD - loop.time()
            if wait > 0:
                await asyncio.sleep(wait)
            if console.pending_hand is not None and console.session is session:
                session.hand(console.pending_hand)
                console.pending_hand = None
                flushed = loop.time()
        if console.status == "starting" and session.running:
            console.status = "running"
            _broadcast_status(console)
        if not session.all_alive:
            await _stop(console)
            continue
        if session.newest() != console.sent_k:  # a sample not streamed yet
            state = console.state()
            if state is not None:
                console.sent_k = state["k"]
                _broadcast(console, {"type": "state", "state": state}, droppable=True)


async def _background(app, console):
    app["stream"] = asyncio.get_running_loop().create_task(_stream(console))


async def _cleanup(app, console):
    app["stream"].cancel()
    if console.session is not None:
        await asyncio.to_thread(console.stop_and_write)

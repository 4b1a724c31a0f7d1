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
from .session import SESSION_FILES, Session, hand_columns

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

        if key not in {k for k, _, _ in CONTROLS}:
            return f"{key}: not a setting of the console ({', '.join(k for k, _, _ in CONTROLS)})"
        trial = dict(self.settings, **{key: value})
        try:
            scenario = load_scenario(self.source, controller=self._controller(trial),
                                     overrides=self._overrides(trial))
        except ScenarioError as exc:
            return str(exc)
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

    def start(self):
        """A session of the present settings; returns None or the refusal's line."""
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
        self.status = "starting"
        self.message = None
        return None

    def hand(self, x):
        """Pass the person's position on to the running session, once checked: ``l``
        finite numbers that both arms can reach; returns None or the refusal's line."""
        if self.session is None:
            return None
        l = self.views()["l"]
        if not isinstance(x, list) or len(x) != l or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                for v in x):
            return f"x_h: expected {l} finite numbers (m from the start pose)"
        from ..scenario.arms import check_reach

        # the reach of the paper's arm, in closed form, at every event; a URDF arm's (its
        # inverse kinematics, milliseconds) is left to the station's bound and the
        # scenario's envelope
        if all(self.scenario[s]["model"] == "two-link" for s in ("master", "slave")):
            try:
                check_reach(self.scenario, [tuple(float(v) for v in x)], "x_h")
            except ScenarioError as exc:
                return str(exc)
        self.session.hand(x)
        self.message = None
        return None

    def stop_and_write(self):
        """Stop the session (blocking: run it off the event loop) and write its folder."""
        session, self.session = self.session, None
        if session is None:
            return None
        session.stop()
        said = io.StringIO()
        folder = session.finish(said)
        self.status = "idle"
        self.message = (f"session written: {folder.name}" if folder is not None else
                        "the session recorded nothing (the stations' logs say why: "
                        f"{session.folder / 'stations'})")
        return folder

    # ------------------------------------------------------------------ the view

    def views(self):
        """The geometry the page draws: the task, the arms at rest, the wall."""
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
    from ..models.environment import normal_axis

    sim = scenario["simulation"]
    arms = {s: arm_setup(scenario[s], 1.0, sim["gravity"]) for s in ("master", "slave")}
    l = arms["master"].l
    env = scenario["environment"]
    found = normal_axis(env.get("normal")) if env["model"] == "wall" else None
    wall = None if found is None else {"axis": int(found[0]), "sign": float(found[1]),
                                       "at": float(found[1] * env["wall_x"])}
    return {"l": l, "dt": float(sim["dt"]), "columns": hand_columns(l), "wall": wall,
            "reach": float(sum(_link_lengths(arms["master"]))), "arms": arms}


def _link_lengths(arm):
    from ..models.arms import joint_positions, make_arm_data

    pts = np.asarray(joint_positions(arm.model, arm.q0, make_arm_data(arm.model)))
    return np.linalg.norm(np.diff(pts, axis=0), axis=1)


def _arm_points(console, st):
    """Each arm's joint positions from its joint angles in the state, as displacements
    from its start tip (the frame of the trace's positions)."""
    from ..models.arms import joint_positions, make_arm_data

    geo = console.views()
    out = []
    for side, prefix in (("master", "qm"), ("slave", "qs")):
        arm = geo["arms"][side]
        data = geo.setdefault(f"data_{side}", make_arm_data(arm.model))
        q = np.array([st.get(f"{prefix}{i + 1}") or 0.0 for i in range(arm.n)])
        pts = np.asarray(joint_positions(arm.model, q, data))[:, :geo["l"]]
        out.append((pts - np.asarray(arm.x0)[:geo["l"]]).round(6).tolist())
    return out


# --------------------------------------------------------------------------- the app

def _token_of(request):
    return request.query.get("token") or request.cookies.get(TOKEN_COOKIE) or ""


def make_app(console, host, port):
    """The aiohttp application of ``console`` served at ``host:port``."""
    loopback = host in LOOPBACK
    allowed_hosts = {f"{h}:{port}" for h in ("127.0.0.1", "localhost", "[::1]", host)}

    @web.middleware
    async def guard(request, handler):
        if not hmac.compare_digest(_token_of(request).encode(), console.token.encode()):
            return web.Response(status=403, text="403: the console's token is required "
                                                 "(the URL it printed)\n")
        if loopback and request.host not in allowed_hosts:
            return web.Response(status=403, text=f"403: host {request.host!r} is not this "
                                                 "console's\n")
        return await handler(request)

    async def index(request):
        page = (STATIC / "index.html").read_text()
        response = web.Response(text=page, content_type="text/html")
        response.set_cookie(TOKEN_COOKIE, console.token, httponly=True, samesite="Strict",
                            path="/")
        return response

    async def sessions(request):
        return web.json_response(console.sessions())

    async def socket(request):
        origin = request.headers.get("Origin")
        if origin != f"http://{request.host}":
            return web.Response(status=403, text=f"403: a WebSocket from origin {origin!r} "
                                                 "is refused\n")
        ws = web.WebSocketResponse(heartbeat=10.0, max_msg_size=1 << 16)
        await ws.prepare(request)
        console.clients.add(ws)
        try:
            await ws.send_json(_hello(console))
            async for msg in ws:
                if msg.type != WSMsgType.TEXT:
                    continue
                reply = await _handle(console, msg.data)
                if reply is not None:
                    await ws.send_json(reply)
        finally:
            console.clients.discard(ws)
        return ws

    app = web.Application(middlewares=[guard])
    app.router.add_get("/", index)
    app.router.add_get("/api/sessions", sessions)
    app.router.add_get("/ws", socket)
    app.router.add_static("/static/", STATIC, follow_symlinks=False)
    app.on_startup.append(lambda app: _background(app, console))
    app.on_cleanup.append(lambda app: _cleanup(app, console))
    return app


def _hello(console):
    geo = console.views()
    return {"type": "hello", "l": geo["l"], "dt": geo["dt"], "wall": geo["wall"],
            "reach": geo["reach"], "controls": [list(c) for c in CONTROLS],
            "values": console.values(), "sessions": console.sessions(),
            "status": console.status, "controllers": _controller_names()}


def _controller_names():
    from ..controllers import CONTROLLERS

    return list(CONTROLLERS)


async def _handle(console, text):
    try:
        msg = json.loads(text)
        op = msg["op"]
    except (ValueError, KeyError, TypeError):
        return {"type": "reply", "id": None, "error": "not a message of the console"}
    ident = msg.get("id")
    if op == "hand":
        error = console.hand(msg.get("x"))
        if error is not None and error != console.message:
            console.message = error  # said once, not at every pointer event
            return {"type": "reply", "id": None, "error": error}
        return None
    if op == "set":
        error = console.set(msg.get("key"), msg.get("value"))
        if error is None:
            await _broadcast(console, {"type": "values", "values": console.values()})
        return {"type": "reply", "id": ident, "error": error}
    if op == "start":
        error = console.start()
        await _broadcast_status(console)
        return {"type": "reply", "id": ident, "error": error}
    if op in ("stop", "reset"):
        if console.session is not None:
            console.status = "stopping"
            await _broadcast_status(console)
            await asyncio.to_thread(console.stop_and_write)
        if op == "reset":
            console.reset()
            await _broadcast(console, {"type": "values", "values": console.values()})
        await _broadcast_status(console)
        return {"type": "reply", "id": ident, "error": None}
    return {"type": "reply", "id": ident, "error": f"{op!r}: not an operation of the console"}


async def _broadcast(console, message):
    for ws in list(console.clients):
        try:
            await ws.send_json(message)
        except (ConnectionError, RuntimeError):
            console.clients.discard(ws)


async def _broadcast_status(console):
    await _broadcast(console, {"type": "status", "status": console.status,
                               "message": console.message,
                               "session": (console.session.folder.name
                                           if console.session is not None else None),
                               "sessions": console.sessions()})


async def _stream(console):
    """State to every page as each master sample comes (:data:`STREAM_RATE`, the
    stations' monitor rate), without waiting for a tick; a session that ended by itself
    (its duration, a fault) is written and said."""
    loop = asyncio.get_running_loop()
    arrived = asyncio.Event()
    watched = None
    while True:
        try:  # a new sample, or a look at the session's health every 0.2 s
            await asyncio.wait_for(arrived.wait(), 0.2)
        except asyncio.TimeoutError:
            pass
        arrived.clear()
        session = console.session
        if session is None:
            continue
        if session is not watched:
            session.on_sample = lambda: loop.call_soon_threadsafe(arrived.set)
            watched = session
        if console.status == "starting" and session.running:
            console.status = "running"
            await _broadcast_status(console)
        if console.status in ("starting", "running") and not session.alive:
            console.status = "stopping"
            await _broadcast_status(console)
            await asyncio.to_thread(console.stop_and_write)
            await _broadcast_status(console)
            continue
        state = console.state()
        if state is not None and console.clients:
            await _broadcast(console, {"type": "state", "state": state})


async def _background(app, console):
    app["stream"] = asyncio.get_running_loop().create_task(_stream(console))


async def _cleanup(app, console):
    app["stream"].cancel()
    if console.session is not None:
        await asyncio.to_thread(console.stop_and_write)

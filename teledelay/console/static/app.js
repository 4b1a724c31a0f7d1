// teledelay console: the operator station's page. Plain JavaScript, no build step.
//
// The state streams in over the WebSocket (about 50 samples a second); the page draws
// the newest one at every animation frame, and keeps the last 10 s for the strip
// charts. The person's hand reference x_h is sent at the rate of the input events.
// window.teledelay is the script interface (docs/console.md).
"use strict";

(function () {
  const WINDOW = 10.0;           // s of strip chart
  const KEY_STEP = 0.002;        // m per arrow key press
  const STICK_SPEED = 0.1;       // m/s at full deflection of a gamepad stick
  const FORCE_SCALE = 0.25;      // m of arrow per N
  const RUMBLE_FULL = 2.0;       // N of |f_m| for a full rumble
  const ZOOM_RANGE = [0.5, 16];  // the wheel's zoom, about the start pose

  const api = {
    state: null, connected: false, error: null,
    toScreen: null, start: null, stop: null, reset: null, set: null,
  };
  window.teledelay = api;

  const $ = (id) => document.getElementById(id);
  const view = $("view"), side = $("side"), charts = $("charts");
  let hello = null;                // what the server said first
  let ws = null;
  let nextId = 1;
  const pending = new Map();       // request id -> resolve
  const history = [];              // the last WINDOW s of states
  let hand = null;                 // the hand reference x_h (l,), m from the start pose
  let dragging = false;
  let lastRumble = 0;
  let dirty = true;                // something new to draw
  let lastCharts = 0;              // when the strip charts were last drawn (ms)
  let zoom = 1;                    // the views' zoom (the wheel), 1: the whole arm
  const CHART_PERIOD = 100;        // ms: the strip charts at 10 Hz, the view at each sample

  // ------------------------------------------------------------------ the socket

  function connect() {
    const scheme = location.protocol === "https:" ? "wss:" : "ws:";
    // the token of the page's own address when it has one (the cookie stands in for it)
    const token = new URLSearchParams(location.search).get("token");
    const query = token ? `?token=${encodeURIComponent(token)}` : "";
    ws = new WebSocket(`${scheme}//${location.host}/ws${query}`);
    ws.onopen = () => { api.connected = true; showLink(); };
    ws.onclose = () => {
      api.connected = false; showLink();
      for (const resolve of pending.values()) resolve("the console closed the connection");
      pending.clear();
      setTimeout(connect, 1000);
    };
    ws.onmessage = (ev) => receive(JSON.parse(ev.data));
  }

  function showLink() {
    const el = $("link");
    el.textContent = api.connected ? "connected" : "disconnected";
    el.className = api.connected ? "on" : "off";
  }

  function request(msg) {
    return new Promise((resolve) => {
      if (!api.connected) { resolve("not connected to the console"); return; }
      const id = nextId++;
      pending.set(id, resolve);
      ws.send(JSON.stringify({ ...msg, id }));
    });
  }

  function receive(msg) {
    if (msg.type === "hello") {
      hello = msg;
      if (hand === null) hand = new Array(msg.l).fill(0);
      side.hidden = msg.l !== 3;
      buildControls(msg);
      showValues(msg.values);
      showSessions(msg.sessions);
      showStatus(msg.status, null);
    } else if (msg.type === "state") {
      api.state = msg.state;
      dirty = true;
      history.push(msg.state);
      const t = msg.state.t;
      while (history.length && history[0].t < t - WINDOW) history.shift();
    } else if (msg.type === "reply") {
      const resolve = pending.get(msg.id);
      pending.delete(msg.id);
      api.error = msg.error;
      $("error").textContent = msg.error || "";
      if (resolve) resolve(msg.error);
    } else if (msg.type === "values") {
      showValues(msg.values);
    } else if (msg.type === "status") {
      showStatus(msg.status, msg.message);
      if (msg.sessions) showSessions(msg.sessions);
      if (msg.status === "starting") { history.length = 0; api.state = null; }
    }
  }

  function showStatus(status, message) {
    $("status").textContent = status + (message ? ` (${message})` : "");
  }

  function showSessions(list) {
    const ol = $("sessions");
    ol.replaceChildren(...list.map((s) => {
      const li = document.createElement("li");
      li.textContent = s.samples === undefined ? `${s.name}: running, or written in part` :
        `${s.name}: ${s.controller}, ${s.samples} samples, ${s.status}; ` +
        `${(s.files || []).join(" ")}`;
      return li;
    }));
  }

  // ------------------------------------------------------------------ the controls

  function buildControls(msg) {
    const form = $("controls");
    form.replaceChildren();
    for (const [key, label, unit] of msg.controls) {
      const row = document.createElement("label");
      const name = document.createElement("span");
      name.textContent = label;
      let input;
      if (key === "controller") {
        input = document.createElement("select");
        for (const c of msg.controllers) {
          const o = document.createElement("option");
          o.value = o.textContent = c;
          input.append(o);
        }
      } else {
        input = document.createElement("input");
        input.type = "text";
        input.inputMode = "decimal";
      }
      input.dataset.key = key;
      input.id = "control-" + key.replace(/\./g, "-");
      input.addEventListener("change", async () => {
        const value = key === "controller" ? input.value : Number(input.value);
        const error = await api.set(key, Number.isNaN(value) ? input.value : value);
        input.setAttribute("aria-invalid", error ? "true" : "false");
      });
      const u = document.createElement("span");
      u.textContent = unit;
      row.append(name, input, u);
      form.append(row);
    }
  }

  function showValues(values) {
    for (const [key, value] of Object.entries(values)) {
      const input = document.querySelector(`[data-key="${key}"]`);
      if (input && document.activeElement !== input) input.value = value;
    }
  }

  api.set = (key, value) => request({ op: "set", key, value });
  api.start = () => request({ op: "start" });
  api.stop = () => request({ op: "stop" });
  api.reset = () => request({ op: "reset" });
  $("start").onclick = () => api.start();
  $("stop").onclick = () => api.stop();
  $("reset").onclick = () => api.reset();

  // ------------------------------------------------------------------ geometry

  // Each canvas shows two task axes at one scale, centred on the arms' base and the
  // start pose. Positions are displacements from the start pose, as in the trace.
  // Zoomed in, the centre moves from half-way to the base to the start pose itself.
  function frame(canvas, axes) {
    const s = api.state;
    const reach = hello ? hello.reach : 0.4;
    let base = [0, 0, 0];
    if (s && s.arm_master) base = s.arm_master[0];
    const cx = base[axes[0]] / (2 * zoom), cy = base[axes[1]] / (2 * zoom);
    const span = Math.max(reach * 0.62, 0.1) / zoom;  // half the width shown, m
    const scale = Math.min(canvas.width, canvas.height) / (2 * span);
    return {
      axes,
      px: (p) => [canvas.width / 2 + (p[axes[0]] - cx) * scale,
                  canvas.height / 2 - (p[axes[1]] - cy) * scale],
      world: (x, y) => [cx + (x - canvas.width / 2) / scale, cy - (y - canvas.height / 2) / scale],
      scale,
    };
  }

  // The task axes a view shows (and a drag in it moves): the top view x and y, the
  // side view x and z.
  function axesOf(canvas) {
    return canvas === side ? [0, 2] : [0, 1];
  }

  // The view the keys and the left stick move in: in space, the one that shows the
  // wall's normal (the side view for a table); the remaining axis is on PageUp and
  // PageDown and on the right stick.
  function dragCanvas() {
    return hello && hello.l === 3 && hello.wall && hello.wall.axis === 2 ? side : view;
  }

  function dragAxes() {
    return axesOf(dragCanvas());
  }

  function otherAxis() {
    if (!hello || hello.l === 2) return null;
    const [a, b] = dragAxes();
    return [0, 1, 2].find((i) => i !== a && i !== b);
  }

  api.toScreen = (p, which) => {
    const canvas = which === "top" ? view : which === "side" ? side : dragCanvas();
    const f = frame(canvas, axesOf(canvas));
    const [x, y] = f.px(p);
    const r = canvas.getBoundingClientRect();
    return [r.left + x * r.width / canvas.width, r.top + y * r.height / canvas.height];
  };

  // ------------------------------------------------------------------ the hand

  function sendHand() {
    dirty = true;
    if (ws && api.connected && hand) ws.send(JSON.stringify({ op: "hand", x: hand }));
  }

  function pointerTo(ev) {
    const canvas = ev.currentTarget;
    const r = canvas.getBoundingClientRect();
    const f = frame(canvas, axesOf(canvas));
    const [u, v] = f.world((ev.clientX - r.left) * canvas.width / r.width,
                           (ev.clientY - r.top) * canvas.height / r.height);
    const [a, b] = f.axes;
    hand[a] = u;
    hand[b] = v;
    sendHand();
  }

  for (const canvas of [view, side]) {
    canvas.addEventListener("pointerdown", (ev) => {
      if (canvas.hidden) return;
      dragging = true;
      canvas.setPointerCapture(ev.pointerId);
      canvas.focus();
      pointerTo(ev);
    });
    canvas.addEventListener("pointermove", (ev) => { if (dragging) pointerTo(ev); });
    canvas.addEventListener("pointerup", () => { dragging = false; });
    canvas.addEventListener("pointercancel", () => { dragging = false; });
    canvas.addEventListener("wheel", (ev) => {
      ev.preventDefault();
      zoom = Math.min(ZOOM_RANGE[1], Math.max(ZOOM_RANGE[0], zoom * Math.exp(-ev.deltaY * 0.001)));
      dirty = true;
    }, { passive: false });
  }

  document.addEventListener("keydown", (ev) => {
    if (!hand || ev.target instanceof HTMLInputElement || ev.target instanceof HTMLSelectElement)
      return;
    const [a, b] = dragAxes();
    const c = otherAxis();
    const moves = { ArrowRight: [a, 1], ArrowLeft: [a, -1], ArrowUp: [b, 1], ArrowDown: [b, -1] };
    if (c !== null) Object.assign(moves, { PageUp: [c, 1], PageDown: [c, -1] });
    const m = moves[ev.key];
    if (!m) return;
    ev.preventDefault();
    hand[m[0]] += m[1] * KEY_STEP;
    sendHand();
  });

  let lastPad = null;
  function pollGamepad(now) {
    const pads = navigator.getGamepads ? navigator.getGamepads() : [];
    const pad = [...pads].find((p) => p);
    if (pad && hand) {
      const dt = lastPad === null ? 0 : (now - lastPad) / 1000;
      const [a, b] = dragAxes();
      const dead = (v) => (Math.abs(v) < 0.1 ? 0 : v);
      const ux = dead(pad.axes[0] || 0), uy = dead(pad.axes[1] || 0);
      const c = otherAxis();
      const uz = c === null ? 0 : dead(pad.axes[3] || 0);  // the right stick, up and down
      if (ux || uy || uz) {
        hand[a] += ux * STICK_SPEED * dt;
        hand[b] -= uy * STICK_SPEED * dt;
        if (uz) hand[c] -= uz * STICK_SPEED * dt;
        sendHand();
      }
      // a crude force cue: the rumble follows |f_m| (no direction, no fidelity)
      const s = api.state;
      if (s && pad.vibrationActuator && now - lastRumble > 100) {
        const fm = Math.hypot(s.fmx || 0, s.fmy || 0, s.fmz || 0);
        pad.vibrationActuator.playEffect("dual-rumble", {
          duration: 100, strongMagnitude: Math.min(1, fm / RUMBLE_FULL), weakMagnitude: 0,
        }).catch(() => {});
        lastRumble = now;
      }
    }
    lastPad = now;
  }

  // ------------------------------------------------------------------ drawing

  function vec(s, prefix, l) {
    return "xyz".slice(0, l).split("").map((c) => s[prefix.replace("#", c)] ?? 0);
  }

  function arrow(ctx, f, from, force, color) {
    const to = from.map((v, i) => v + force[i] * FORCE_SCALE);
    const a = f.px(from), b = f.px(to);
    const len = Math.hypot(b[0] - a[0], b[1] - a[1]);
    if (len < 2) return;
    ctx.strokeStyle = ctx.fillStyle = color;
    ctx.lineWidth = 2;
    ctx.beginPath(); ctx.moveTo(...a); ctx.lineTo(...b); ctx.stroke();
    const ang = Math.atan2(b[1] - a[1], b[0] - a[0]);
    ctx.beginPath();
    ctx.moveTo(...b);
    ctx.lineTo(b[0] - 8 * Math.cos(ang - 0.4), b[1] - 8 * Math.sin(ang - 0.4));
    ctx.lineTo(b[0] - 8 * Math.cos(ang + 0.4), b[1] - 8 * Math.sin(ang + 0.4));
    ctx.fill();
  }

  function drawView(canvas, axes) {
    const ctx = canvas.getContext("2d");
    ctx.clearRect(0, 0, canvas.width, canvas.height);
    const s = api.state;
    const l = hello ? hello.l : 2;
    const f = frame(canvas, axes);
    const css = getComputedStyle(document.documentElement);
    const color = (n) => css.getPropertyValue(n).trim();
    ctx.font = "12px system-ui";
    ctx.fillStyle = "#555";
    ctx.fillText(`${"xyz"[axes[0]]} →, ${"xyz"[axes[1]]} ↑ (m, from the start pose)`, 8, 16);
    // the wall or table: the plane where the normal's coordinate is wall_x
    if (hello && hello.wall && axes.includes(hello.wall.axis)) {
      ctx.strokeStyle = color("--wall");
      ctx.lineWidth = 4;
      const at = hello.wall.at;
      const p = [0, 0, 0], q = [0, 0, 0];
      const other = axes.find((a) => a !== hello.wall.axis);
      p[hello.wall.axis] = q[hello.wall.axis] = at;
      p[other] = -10; q[other] = 10;
      ctx.beginPath(); ctx.moveTo(...f.px(p)); ctx.lineTo(...f.px(q)); ctx.stroke();
    }
    if (s) {
      for (const [key, name] of [["arm_master", "--master"], ["arm_slave", "--slave"]]) {
        const pts = s[key];
        if (!pts) continue;
        ctx.strokeStyle = ctx.fillStyle = color(name);
        ctx.lineWidth = key === "arm_master" ? 9 : 3;   // the slave thin, over the master
        ctx.globalAlpha = key === "arm_master" ? 0.45 : 1.0;
        ctx.beginPath();
        pts.forEach((p, i) => (i ? ctx.lineTo(...f.px(p)) : ctx.moveTo(...f.px(p))));
        ctx.stroke();
        for (const p of pts) {
          const [x, y] = f.px(p);
          ctx.beginPath(); ctx.arc(x, y, 4, 0, 2 * Math.PI); ctx.fill();
        }
        ctx.globalAlpha = 1;
      }
      const xm = vec(s, "#m", l), xs = vec(s, "#s", l);
      if ("xs_pred" in s && s.xs_pred !== null) {   // the master's predictor, along x
        const pred = [...xs];
        pred[0] = s.xs_pred;
        if ("ys_pred" in s) pred[1] = s.ys_pred;
        const [x, y] = f.px(pred);
        ctx.strokeStyle = color("--pred");
        ctx.lineWidth = 2;
        ctx.beginPath(); ctx.arc(x, y, 8, 0, 2 * Math.PI); ctx.stroke();
      }
      arrow(ctx, f, xm, vec(s, "fh#", l), color("--hand"));
      arrow(ctx, f, xm, vec(s, "fm#", l), color("--master"));
      arrow(ctx, f, xs, vec(s, "fe#", l), color("--fe"));
    }
    if (hand) {
      const [x, y] = f.px(hand.concat([0, 0, 0]).slice(0, 3));
      ctx.fillStyle = color("--hand");
      ctx.beginPath(); ctx.arc(x, y, 6, 0, 2 * Math.PI); ctx.fill();
    }
  }

  function drawCharts() {
    const ctx = charts.getContext("2d");
    ctx.clearRect(0, 0, charts.width, charts.height);
    const css = getComputedStyle(document.documentElement);
    const color = (n) => css.getPropertyValue(n).trim();
    const axis = hello && hello.wall ? "xyz"[hello.wall.axis] : "x";
    const panels = [
      [`position along ${axis} (m)`, [[`${axis}h`, "--hand"], [`${axis}m`, "--master"],
                                      [`${axis}s`, "--slave"]]],
      [`force along ${axis} (N)`, [[`fh${axis}`, "--hand"], [`fm${axis}`, "--master"],
                                   [`fe${axis}`, "--fe"]]],
      ["packet age (s)", [["delay_forward", "--slave"], ["delay_backward", "--master"]]],
    ];
    const w = charts.width / panels.length;
    const h = charts.height;
    const t1 = history.length ? history[history.length - 1].t : WINDOW;
    panels.forEach(([title, series], i) => {
      const x0 = i * w + 46, x1 = (i + 1) * w - 10, y0 = 22, y1 = h - 24;
      let lo = Infinity, hi = -Infinity;
      for (const s of history) for (const [c] of series) {
        const v = s[c];
        if (v !== null && v !== undefined) { lo = Math.min(lo, v); hi = Math.max(hi, v); }
      }
      if (!Number.isFinite(lo)) { lo = -1; hi = 1; }
      if (hi - lo < 1e-9) { hi += 0.5 * (Math.abs(hi) || 1e-3); lo -= 0.5 * (Math.abs(lo) || 1e-3); }
      const X = (t) => x0 + (t - (t1 - WINDOW)) / WINDOW * (x1 - x0);
      const Y = (v) => y1 - (v - lo) / (hi - lo) * (y1 - y0);
      ctx.strokeStyle = "#ccc"; ctx.lineWidth = 1;
      ctx.strokeRect(x0, y0, x1 - x0, y1 - y0);
      ctx.fillStyle = "#333"; ctx.font = "12px system-ui";
      ctx.fillText(title, x0, 14);
      ctx.fillText(hi.toPrecision(3), i * w + 2, y0 + 10);
      ctx.fillText(lo.toPrecision(3), i * w + 2, y1);
      ctx.fillText(`last ${WINDOW} s`, x1 - 60, h - 6);
      for (const [c, name] of series) {
        ctx.strokeStyle = color(name); ctx.lineWidth = 1.5;
        ctx.beginPath();
        let on = false;
        for (const s of history) {
          const v = s[c];
          if (v === null || v === undefined) { on = false; continue; }
          if (on) ctx.lineTo(X(s.t), Y(v)); else { ctx.moveTo(X(s.t), Y(v)); on = true; }
        }
        ctx.stroke();
      }
    });
  }

  // Each animation frame draws what is new since the last one: the page's own cost is
  // the streamed samples' rate, not the display's (on a small machine it shares the
  // cores with the stations)
  function draw(now) {
    pollGamepad(now);
    if (dirty) {
      dirty = false;
      if (hello && hello.l === 3) {
        drawView(view, [0, 1]);    // top
        drawView(side, [0, 2]);    // side
      } else {
        drawView(view, [0, 1]);
      }
    }
    if (now - lastCharts >= CHART_PERIOD && history.length) {
      lastCharts = now;
      drawCharts();
    }
    requestAnimationFrame(draw);
  }

  connect();
  requestAnimationFrame(draw);
})();

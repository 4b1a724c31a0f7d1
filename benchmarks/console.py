"""The console's figures on this machine: run on demand, prints figures.

    python benchmarks/console.py                # 20 s each
    python benchmarks/console.py --duration 10
    python benchmarks/console.py --realtime     # both runs' stations under SCHED_FIFO

Needs the console extra, Playwright and Chromium (as the browser tests do). Prints:

1. the loop's period p99 and deadline misses of ``teledelay live paper-fig3`` without a
   page, then of a console session of the same length with a page open and streaming
   (headless Chromium), same scenario, one after the other;
2. the pointer-to-display latency, with the emulated delay at 0 each way: from a
   pointer event (a jump of the hand reference by 1 cm, stamped in the page by its own
   ``pointermove`` listener) to the first animation frame that draws the master
   station's response to it, the hand force ``f_h``, which steps at the sample the
   station applies the position (median and 95th percentile over the jumps);
3. the stream's rate (state messages per second) and its size (bytes per second);
4. the CPU the console's server process used, and each station's, as a share of one
   core over the session.
"""

import argparse
import json
import os
import pathlib
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np

# the stream counted inside the page: its state messages and their size (forwarding each
# frame to this process through the browser's debugging protocol would cost the browser
# and this process a share of a core, on the same two cores as the loop)
COUNTER = r"""
window.__stream = { n: 0, bytes: 0 };
const Native = window.WebSocket;
window.WebSocket = function (...args) {
  const ws = new Native(...args);
  ws.addEventListener("message", (ev) => {
    if (ev.data.startsWith('{"type": "state"') || ev.data.startsWith('{"type":"state"')) {
      window.__stream.n += 1;
      window.__stream.bytes += ev.data.length;
    }
  });
  return ws;
};
window.WebSocket.prototype = Native.prototype;
"""

PROBE = r"""
() => {
  window.__probe = { events: [], frames: [] };
  let armed = null, base = null;
  document.getElementById("view").addEventListener("pointermove", () => {
    const s = window.teledelay.state;
    armed = performance.now();
    base = s ? s.fhx : null;
  });
  function tick(now) {
    const s = window.teledelay.state;
    if (armed !== null && s && base !== null && Math.abs(s.fhx - base) > 0.02) {
      window.__probe.events.push(now - armed);
      armed = null;
    }
    requestAnimationFrame(tick);
  }
  requestAnimationFrame(tick);
}
"""


def cpu_seconds(pid):
    """User and system CPU time of a process so far, s (Linux /proc)."""
    fields = pathlib.Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def children(pid):
    found = []
    for task in pathlib.Path("/proc").glob("[0-9]*"):
        try:
            stat = (task / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(stat[1]) == pid:
            found.append(int(task.name))
    return found


def browser_pids(names=("chrom", "headless_shell")):
    """The processes of Chromium (headless) now (or of the commands named ``names``)."""
    found = []
    for task in pathlib.Path("/proc").glob("[0-9]*"):
        try:
            if (task / "comm").read_text().strip().startswith(names):
                found.append(int(task.name))
        except OSError:
            continue
    return found


def unboost(pids):
    """Set the threads of ``pids`` that run at a negative nice value to nice 0; returns
    how many. Chromium raises the priority of its browser, I/O and compositor threads
    to nice -8 where it may, that is when it runs as root (as here, and in CI); run by
    a person, as a user, it may not, and they stay at 0. Without this the page's
    threads would outweigh the stations' 6.5 to 1 under the fair scheduler."""
    changed = 0
    for pid in pids:
        for task in pathlib.Path(f"/proc/{pid}/task").glob("[0-9]*"):
            try:
                tid = int(task.name)
                if os.getpriority(os.PRIO_PROCESS, tid) < 0:
                    os.setpriority(os.PRIO_PROCESS, tid, 0)
                    changed += 1
            except OSError:
                continue
    return changed


def live_figures(duration, out, realtime):
    subprocess.run([sys.executable, "-m", "teledelay.cli", "live", "paper-fig3", "--set",
                    f"simulation.duration={duration}", "--out", str(out)]
                   + (["--realtime"] if realtime else []), check=True, capture_output=True)
    return json.loads((out / "loop.json").read_text())


def say(name, loop):
    for side in ("master", "slave"):
        t = loop[side]
        print(f"  {name:<22} {side:<6} period p99 {t['period_p99'] * 1e3:.4f} ms, max "
              f"{t['period_max'] * 1e3:.3f} ms, deadline misses {t['deadline_misses']} "
              f"of {t['samples']}")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=20.0, help="s per run (default 20)")
    parser.add_argument("--realtime", action="store_true",
                        help="both runs' stations under SCHED_FIFO (--realtime)")
    parser.add_argument("--boosted-browser", action="store_true",
                        help="leave the browser's threads at the priority Chromium gives "
                             "them as root (default: nice 0, as a user's browser runs)")
    args = parser.parse_args(argv)
    from playwright.sync_api import sync_playwright

    chromium = shutil.which("chromium")
    tmp = pathlib.Path(tempfile.mkdtemp(prefix="teledelay-console-bench-"))
    print(f"load before: {os.getloadavg()[0]:.2f}")
    print("1. loop timing, paper-fig3 (0.4 s each way)")
    say("live, no page", live_figures(args.duration, tmp / "live", args.realtime))

    proc = subprocess.Popen([sys.executable, "-m", "teledelay.cli", "console", "paper-fig3",
                             "--port", "0", "--out", str(tmp / "sessions"), "--duration",
                             str(args.duration + 60)] + (["--realtime"] if args.realtime else []),
                            stdout=subprocess.PIPE, text=True)
    url = proc.stdout.readline().strip().split(" ", 1)[1]
    try:
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=chromium, headless=True,
                                         args=["--no-sandbox"])
            page = browser.new_page(viewport={"width": 1180, "height": 900})
            page.add_init_script(COUNTER)
            page.goto(url)
            page.wait_for_function("window.teledelay.connected")
            boost = not args.boosted_browser
            session_loop = run_session(page, proc, tmp, args.duration, boost)
            say("console, page open", session_loop)

            print("2. pointer to display, delay 0 each way")
            for key in ("delay.forward", "delay.backward"):
                assert page.evaluate(f"window.teledelay.set('{key}', 0)") is None
            page.evaluate("window.teledelay.start()")
            page.wait_for_function("window.teledelay.state && window.teledelay.state.k > 500",
                                   timeout=90000)
            page.evaluate(PROBE)
            x0, y0 = page.evaluate("window.teledelay.toScreen([0, 0])")
            x1, y1 = page.evaluate("window.teledelay.toScreen([0.01, 0])")
            for i in range(40):
                page.mouse.move(x1 if i % 2 == 0 else x0, y1 if i % 2 == 0 else y0)
                if i == 0:
                    page.mouse.down()
                time.sleep(0.4)
            page.mouse.up()
            ms = np.array(page.evaluate("window.__probe.events"))
            page.evaluate("window.teledelay.stop()")
            print(f"  {ms.size} jumps: median {np.median(ms):.1f} ms, p95 "
                  f"{np.percentile(ms, 95):.1f} ms, max {ms.max():.1f} ms")
            browser.close()
    finally:
        proc.terminate()
        proc.wait(timeout=60)
    print(f"load after: {os.getloadavg()[0]:.2f}")
    return 0


def run_session(page, proc, tmp, duration, unboosted=True):
    """One session of ``duration`` s with the page streaming; prints the stream's and the
    processes' figures, returns the session's ``loop.json``."""
    page.evaluate("window.teledelay.start()")
    page.wait_for_function("window.teledelay.state && window.teledelay.state.k > 0",
                           timeout=90000)
    stations = children(proc.pid)
    browser = browser_pids()
    if unboosted:
        print(f"  the browser's threads at nice -8 set to 0: {unboost(browser)}")
    driver = [p for p in browser_pids(("node",)) if p in children(os.getpid())]
    cpu0 = {p: cpu_seconds(p) for p in [proc.pid] + stations + browser + driver}
    n0, b0 = page.evaluate("[window.__stream.n, window.__stream.bytes]")
    t0 = time.monotonic()
    x0, y0 = page.evaluate("window.teledelay.toScreen([0, 0])")
    x1, y1 = page.evaluate("window.teledelay.toScreen([0.17, 0])")
    page.mouse.move(x0, y0)
    page.mouse.down()
    steps = int(2.0 * 60)
    for i in range(1, steps + 1):
        page.mouse.move(x0 + (x1 - x0) * i / steps, y0 + (y1 - y0) * i / steps)
        time.sleep(1 / 60)
    page.mouse.up()
    # polled 4 times a second, not at every animation frame (the default): the wait
    # itself would be work for the page
    page.wait_for_function(f"window.teledelay.state.t > {duration - 0.5}",
                           timeout=int(duration * 4000), polling=250)
    wall = time.monotonic() - t0
    cpu = {p: cpu_seconds(p) - c for p, c in cpu0.items() if pathlib.Path(f"/proc/{p}").exists()}
    n1, b1 = page.evaluate("[window.__stream.n, window.__stream.bytes]")
    rate = (n1 - n0) / wall
    size = (b1 - b0) / wall
    page.evaluate("window.teledelay.stop()")
    page.wait_for_function("document.getElementById('status').textContent.startsWith('idle')",
                           timeout=120000)
    print(f"3. the stream: {rate:.1f} state messages/s, {size / 1e3:.1f} kB/s")
    print(f"4. CPU over {wall:.1f} s: console server {cpu[proc.pid] / wall * 100:.1f} % of a "
          f"core; stations " + ", ".join(f"{cpu[p] / wall * 100:.1f} %" for p in stations
                                          if p in cpu)
          + f"; the browser (Chromium, {len(browser)} processes) "
            f"{sum(cpu.get(p, 0.0) for p in browser) / wall * 100:.1f} %; the test's driver "
            f"(Playwright) {sum(cpu.get(p, 0.0) for p in driver) / wall * 100:.1f} %")
    folder = sorted((tmp / "sessions").glob("session-*"))[-1]
    return json.loads((folder / "loop.json").read_text())


if __name__ == "__main__":
    sys.exit(main())

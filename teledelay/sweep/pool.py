"""The local worker pool: worker processes, each running one case at a time.

:func:`run_local` starts the workers (the spawn method) and hands them cases down a
pipe each; a worker that dies costs only the case it had, which goes again up to
:data:`MAX_WORKER_DEATHS` times on a new worker. Workers exit by themselves when the
sweep's process is gone (:func:`_exit_with_parent`). The function a worker runs is
passed in (``run``, :func:`teledelay.sweep.runner.run_sweep_case`), imported by module
path in the new process. :func:`kill_hook_for_tests` is the test hook that makes a run kill
its process, as an out-of-memory kill would.
"""

import collections
import os
import signal
import sys
import threading
import time

__all__ = ["MAX_WORKER_DEATHS", "KILL_HOOK"]

MAX_WORKER_DEATHS = 3  # a run whose worker process dies this often is recorded as failed
KILL_HOOK = "TELEDELAY_SWEEP_TEST_KILL"  # test only: a case id whose process kills itself


def kill_hook_for_tests(case):
    """Test only: SIGKILL this process if ``TELEDELAY_SWEEP_TEST_KILL`` holds the id of
    ``case`` (called at the start of every run, in whatever process runs it)."""
    if os.environ.get(KILL_HOOK) == case["id"]:
        os.kill(os.getpid(), getattr(signal, "SIGKILL", signal.SIGTERM))


def _worker_main(conn, run, payload, parent, pdeathsig):
    """A local worker: run the cases that come down ``conn`` (``run(payload, case)``),
    send back their rows; exit when the sweep's process is gone (end of the pipe, a new
    parent, or on Linux the parent-death signal)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the sweep's to handle
    _exit_with_parent(parent, pdeathsig)
    while True:
        try:
            case = conn.recv()
        except (EOFError, OSError):
            return
        if case is None:
            return
        row = run(payload, case)
        try:
            conn.send(row)
        except OSError:
            return


def _exit_with_parent(parent, pdeathsig, every=0.2):
    if pdeathsig and sys.platform.startswith("linux"):
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, int(signal.SIGKILL), 0, 0, 0)  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass

    def watch():  # portable: a worker whose parent has gone is adopted by another
        while True:
            if os.getppid() != parent:
                os._exit(1)
            time.sleep(every)

    if os.getppid() != parent:  # the parent died before the signal was armed
        os._exit(1)
    threading.Thread(target=watch, name="teledelay-parent-watch", daemon=True).start()


def _describe_exit(code):
    if code is not None and code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit status {code}"


def run_local(run, failed, payload, todo, workers, progress):
    """Run ``todo`` on ``workers`` local processes, one case at a time each; yield the
    rows as they come.

    Each worker calls ``run(payload, case)`` (a module-level function: the worker
    imports it by its module path). A worker that dies costs only the case it had: that
    case goes back to the queue (and after :data:`MAX_WORKER_DEATHS` deaths its row is
    ``failed(case, error)``) and a new worker takes the dead one's place. ``progress``
    counts the deaths (``progress.deaths``) and says each (``progress.note``).
    """
    import multiprocessing
    from multiprocessing.connection import wait

    ctx = multiprocessing.get_context("spawn")
    # PR_SET_PDEATHSIG follows the thread that started the worker: only from the main one
    pdeathsig = threading.current_thread() is threading.main_thread()
    queue = collections.deque(todo)
    deaths = collections.Counter()

    def start():
        parent_end, child_end = ctx.Pipe()
        proc = ctx.Process(target=_worker_main,
                           args=(child_end, run, payload, os.getpid(), pdeathsig),
                           name="teledelay-sweep-worker", daemon=True)
        proc.start()
        child_end.close()
        return {"proc": proc, "conn": parent_end, "case": None}

    pool = []
    try:
        pool = [start() for _ in range(min(workers, len(todo)))]
        while queue or any(w["case"] is not None for w in pool):
            for w in pool:
                if w["case"] is None and queue:
                    w["case"] = queue.popleft()
                    try:
                        w["conn"].send(w["case"])
                    except OSError:
                        pass  # the worker is dead: its sentinel says so below
            ready = set(wait([w["conn"] for w in pool if w["case"] is not None]
                             + [w["proc"].sentinel for w in pool]))
            for i, w in enumerate(pool):
                if w["case"] is not None and w["conn"] in ready:
                    try:
                        row = w["conn"].recv()
                    except Exception:  # noqa: BLE001 - it died (or garbled its answer)
                        row = None
                        w["proc"].kill()
                        w["proc"].join()
                    if row is not None:
                        w["case"] = None
                        yield row
                if w["proc"].sentinel not in ready and w["proc"].is_alive():
                    continue
                w["proc"].join()
                w["conn"].close()
                progress.deaths += 1
                case, how = w["case"], _describe_exit(w["proc"].exitcode)
                if case is not None:
                    deaths[case["id"]] += 1
                    n = deaths[case["id"]]
                    what = ", ".join([case["controller"]]
                                     + [f"{k} = {v!r}" for k, v in case["values"].items()])
                    if n >= MAX_WORKER_DEATHS:
                        progress.note(f"sweep: a worker process died ({how}) running {what}, "
                                      f"{n} times: recorded as failed")
                        yield failed(case, f"WorkerDied: the worker process died {n} times "
                                           f"running this case (last: {how}); not tried again")
                    else:
                        progress.note(f"sweep: a worker process died ({how}) running {what}; "
                                      "a new worker runs it again")
                        queue.appendleft(case)
                else:
                    progress.note(f"sweep: an idle worker process died ({how}); replaced")
                pool[i] = start() if queue else {"proc": w["proc"], "conn": w["conn"],
                                                  "case": None, "gone": True}
            pool = [w for w in pool if not w.get("gone")]
    finally:
        for w in pool:  # idle ones are told to stop, busy ones (an interruption) are ended
            try:
                if w["case"] is None:
                    w["conn"].send(None)
                else:
                    w["proc"].terminate()
            except OSError:
                pass
        for w in pool:
            w["proc"].join(timeout=5)
            if w["proc"].is_alive():
                w["proc"].kill()
                w["proc"].join()
            w["conn"].close()

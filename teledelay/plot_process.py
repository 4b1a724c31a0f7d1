"""A run's figure drawn in a second process, started before the run.

Importing matplotlib and drawing ``plot.png`` take about as long as loading the
compiled loop and running a paper scenario (about 0.6 s and 0.5 s on a 2-core machine).
``teledelay run`` therefore starts a :class:`Plotter` first: a forked process that
imports matplotlib and draws a throw-away figure (fonts and text sizes cached) while the
run loads and runs, then draws the run's figure while the run writes its trace. The figure is the one :func:`teledelay.plots.plot_run` draws in the
process itself, which is what happens where a process is not forked (any platform but
Linux, a process with other threads running), and when the second process has gone.
"""

import multiprocessing
import os
import signal
import sys
import threading

__all__ = ["Plotter"]


class Plotter:
    """Draws :func:`teledelay.plots.plot_run` figures, in a second process when it can.

    Call :meth:`draw` with a result and a path, go on with other work, then
    :meth:`wait`: it returns when the file is written and raises what the drawing
    raised. :meth:`close` ends the process (a run that fails before it draws).
    """

    def __init__(self):
        self._conn = self._proc = None
        self._pending = None
        if not sys.platform.startswith("linux") or threading.active_count() > 1:
            return  # fork: Linux's default, and never from a process with other threads
        try:
            ctx = multiprocessing.get_context("fork")
            ours, theirs = ctx.Pipe()
            proc = ctx.Process(target=_serve, args=(theirs, ours), daemon=True,
                               name="teledelay-plot")
            # the child is born with SIGTERM held until its handler is set (_serve), so
            # that close() ends it cleanly however soon it comes
            held = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGTERM})
            try:
                proc.start()
            finally:
                signal.pthread_sigmask(signal.SIG_SETMASK, held)
        except (OSError, ValueError):
            return
        theirs.close()
        self._conn, self._proc = ours, proc

    @property
    def forked(self):
        """Whether the figure is drawn in a second process."""
        return self._proc is not None

    def draw(self, result, path):
        """Start drawing ``result``'s figure into ``path`` (in this process, done when it
        returns, if there is no second one)."""
        if self._pending is not None:
            raise RuntimeError("one figure at a time: wait() for the last one first")
        if self._proc is not None:
            try:
                self._conn.send((result, str(path)))
                self._pending = path
                return
            except (OSError, EOFError, ValueError):
                self.close()
        from .plots import plot_run

        plot_run(result, path)

    def wait(self):
        """Wait for the figure :meth:`draw` started; raise what drawing it raised."""
        path, self._pending = self._pending, None
        if path is None:
            return
        try:
            error = self._conn.recv()
        except (OSError, EOFError):
            error = RuntimeError(f"the process drawing {path} ended before it was written")
        self._end(finished=True)  # it replied: let it exit by itself
        if error is not None:
            raise error

    def close(self):
        """End the second process (nothing pending is drawn): at once, without waiting
        for it to finish importing matplotlib (a run refused at its first key)."""
        self._end(finished=False)

    def _end(self, finished):
        if self._conn is not None:
            self._conn.close()
        if self._proc is not None:
            if not finished:
                self._proc.terminate()
            self._proc.join(timeout=5.0)
            if self._proc.is_alive():
                self._proc.kill()
        self._conn = self._proc = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _warm_up():
    """Draw a figure like a run's into memory: matplotlib's first figure loads its fonts
    and fills its caches of text sizes, a third of the time of the first ``plot.png``.
    Done while the run loads and runs, so the run's figure is a warm one."""
    import io

    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(7.5, 7.5), sharex=True)
    try:
        for i, ax in enumerate(axes):
            ax.plot([0.0, 10.0], [-0.1 * i, 1.5], label="x_m")
            ax.plot([0.0, 10.0], [0.2, -1.0], "--", label="x_s")
            ax.set_ylabel("position (m)" if i == 0 else "force (N)")
            ax.legend(loc="upper right", fontsize=7, ncol=3)
            ax.grid(True, alpha=0.3)
        axes[0].set_title("warm-up: delay 0.4 s / 0.4 s, T = 1 ms", fontsize=10)
        axes[-1].set_xlabel("t (s)")
        fig.tight_layout()
        fig.savefig(io.BytesIO(), format="png", dpi=120)
    finally:
        plt.close(fig)


def _serve(conn, parent_end):
    parent_end.close()
    # ended by close() while it may still be importing: a clean exit, nothing half-written
    signal.signal(signal.SIGTERM, lambda *_: os._exit(0))
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGTERM})
    try:  # the package's own modules are the parent's, already imported: matplotlib
        from .plots import plot_run
    except BaseException as exc:  # reported at the request, as drawing in-process would
        plot_run, failure = None, exc
    if plot_run is not None and not conn.poll():  # the run is still loading or running
        try:
            _warm_up()
        except Exception:  # only a head start: the run's own figure says what fails
            pass
    try:
        result, path = conn.recv()
    except (OSError, EOFError):  # the run failed, or drew nothing
        return
    try:
        if plot_run is None:
            raise failure
        plot_run(result, path)
        reply = None
    except BaseException as exc:
        reply = exc
    try:
        conn.send(reply)
    except Exception:  # an exception that does not pickle: its text
        conn.send(RuntimeError(f"{type(reply).__name__}: {reply}"))

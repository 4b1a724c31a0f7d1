"""A running station's newest samples, streamed out as it runs: what a console draws.

:class:`Monitor` writes to a pipe (or any file descriptor), one JSON object per line:

- first ``{"side": "master", "columns": [...], "dt": 0.001, "every": 20}``, the names
  of the station's trace columns (those of its ``trace.csv``);
- then, every ``every`` samples, ``{"k": k, "t_wall": s, "row": [...]}``: sample ``k``
  as recorded, with the station's wall clock on the common time base of the two
  stations (s);
- last ``{"end": status, "message": ...}``.

The loop never waits for the reader: the descriptor is non-blocking, and a line that
does not fit in the pipe is dropped and counted (:attr:`dropped`), the next one sent
whole. 50 lines a second of 20 to 40 numbers are about 20 kB/s.
"""

import json
import math
import os

__all__ = ["Monitor", "RATE"]

RATE = 50.0  # Hz: the lines a station writes per second (at most one per sample)


class Monitor:
    """The stream of one station's samples to ``fd`` (see the module)."""

    def __init__(self, fd, side, columns, dt, rate=RATE):
        self.fd = int(fd)
        os.set_blocking(self.fd, False)
        self.every = max(1, int(round(1.0 / (rate * dt))))
        self.lines = 0
        self.dropped = 0
        self.closed = False
        self._write({"side": side, "columns": list(columns), "dt": dt, "every": self.every})

    def _write(self, obj):
        if self.closed:
            return
        data = (json.dumps(obj, allow_nan=True) + "\n").encode()
        try:
            written = os.write(self.fd, data)
        except BlockingIOError:
            self.dropped += 1
            return
        except OSError:  # the reader went away: the loop runs on, unwatched
            self.closed = True
            return
        if written < len(data):  # (a line under PIPE_BUF goes in whole or not at all)
            self.closed = True  # a torn line: the stream ends rather than lie
            return
        self.lines += 1

    def sample(self, k, t_wall, row):
        """Sample ``k`` as recorded (``row``), sent every :attr:`every` samples."""
        if k % self.every == 0:
            self._write({"k": int(k), "t_wall": float(t_wall),
                         "row": [float(v) if math.isfinite(v) else None for v in row]})

    def end(self, status, message):
        """The station's last line: how it ended."""
        self._write({"end": status, "message": message})

    def figures(self):
        """What ``loop.json`` says of the stream."""
        return {"lines": int(self.lines), "dropped": int(self.dropped), "every": self.every}

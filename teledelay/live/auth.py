"""Who may talk to a station: the pre-shared key, its file, and the replay window.

Every datagram of a station pair (data, the clock exchange, the pairing, the goodbye)
ends with a tag: BLAKE2b in its keyed mode, a message authentication code by design
(RFC 7693, section 2.9), under the pair's 32-byte key, 16 bytes long (:data:`TAG_SIZE`),
over the whole datagram before it. A datagram whose tag does not check is dropped
before anything of it is read. The standard library's keyed hash is used, not an AEAD:
what a station must be sure of is who sent a packet and that nobody changed it; the
payload (an arm's positions, velocities and forces) is not a secret worth a dependency,
and it travels in the clear. BLAKE2b rather than HMAC-SHA256, both in the standard
library: 0.58 against 1.67 us per 68-byte packet here, for the same 128-bit tag.

Without a key a station signs with :data:`NO_KEY`, 32 zero bytes that anyone has: the
tag then catches corruption and a stranger's datagram format, and authenticates
nothing. That is allowed on a loopback address only (``teledelay station`` refuses
anything else without ``--key``); ``teledelay live`` and the console make a fresh key
for each run.

A key file (:func:`write_key_file`, ``teledelay keygen``) holds the key as 64 hex
digits on one line, readable by its owner only; :func:`read_key_file` refuses one that
anybody else may read, as ssh does.
"""

import hashlib
import hmac
import os
import pathlib
import secrets
import stat

import numpy as np

__all__ = ["KEY_SIZE", "TAG_SIZE", "NO_KEY", "sign", "check", "new_key", "write_key_file",
           "read_key_file", "ReplayWindow", "REPLAY_WINDOW"]

KEY_SIZE = 32
TAG_SIZE = 16
NO_KEY = bytes(KEY_SIZE)
REPLAY_WINDOW = 1024  # samples: how far behind the newest a packet may still come
_PERSON = b"teledelay wire"  # BLAKE2's personalisation: a tag of this use, no other


def sign(key, data):
    """The tag of ``data`` under ``key``."""
    return hashlib.blake2b(data, key=key, digest_size=TAG_SIZE, person=_PERSON).digest()


def check(key, data):
    """Whether ``data`` (a datagram, its tag last) carries the right tag for ``key``."""
    if len(data) < TAG_SIZE:
        return False
    return hmac.compare_digest(sign(key, data[:-TAG_SIZE]), data[-TAG_SIZE:])


def new_key():
    """A fresh key from the operating system's random source."""
    return secrets.token_bytes(KEY_SIZE)


def write_key_file(path, key=None):
    """Write ``key`` (default: a fresh one) to a new file ``path``, mode 0600.

    Refuses (``FileExistsError``) to overwrite a file: a pair's key is replaced on
    purpose, by removing the old one first. Returns the key.
    """
    key = new_key() if key is None else bytes(key)
    if len(key) != KEY_SIZE:
        raise ValueError(f"a key is {KEY_SIZE} bytes, not {len(key)}")
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    try:
        os.write(fd, (key.hex() + "\n").encode())
    finally:
        os.close(fd)
    return key


def read_key_file(path):
    """The key in ``path``; ``ValueError`` naming the file when it cannot be trusted or
    read (missing, readable by others, not 64 hex digits)."""
    path = pathlib.Path(path)
    try:
        info = path.stat()
    except OSError as exc:
        raise ValueError(f"{path}: {exc.strerror.lower()}") from None
    if not stat.S_ISREG(info.st_mode):
        raise ValueError(f"{path}: not a regular file")
    if os.name == "posix" and info.st_mode & 0o077:
        raise ValueError(f"{path}: readable by others (mode {stat.S_IMODE(info.st_mode):04o});"
                         " a key must be its owner's only: chmod 600")
    text = path.read_text(errors="replace").strip()
    try:
        key = bytes.fromhex(text)
    except ValueError:
        key = b""
    if len(key) != KEY_SIZE:
        raise ValueError(f"{path}: expected a key of {2 * KEY_SIZE} hex digits "
                         "(teledelay keygen writes one)")
    if key == NO_KEY:
        raise ValueError(f"{path}: all zeros, the key everybody has (teledelay keygen "
                         "writes a fresh one)")
    return key


class ReplayWindow:
    """Indices that only move forward, with a window for reordering (IPsec's
    anti-replay window, RFC 4303 section 3.4.3).

    An index is fresh when it is newer than every index seen, or within ``size`` of the
    newest and not seen before. :meth:`fresh` only asks; :meth:`mark` records an index
    once its packet has been accepted.
    """

    def __init__(self, size=REPLAY_WINDOW):
        self.size = int(size)
        self.newest = -1
        self._seen = np.full(self.size, -1, dtype=np.int64)

    def fresh(self, index):
        if index > self.newest:
            return True
        return index > self.newest - self.size and self._seen[index % self.size] != index

    def mark(self, index):
        self._seen[index % self.size] = index
        if index > self.newest:
            self.newest = index

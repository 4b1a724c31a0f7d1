"""Packets on the wire: a small fixed header, the payload, and a tag.

Header (little endian, 36 bytes)::

    magic    4 bytes  b"TDLV"
    version  uint8    WIRE_VERSION
    kind     uint8    DATA, SYNC_REQUEST, SYNC_REPLY, BYE or HELLO
    role     uint8    the sender's: MASTER or SLAVE
    (pad)    1 byte
    session  uint64   the pair's session (see :mod:`.pairing`; a HELLO: the sender's nonce)
    index    int64    the sender's sample index (a sequence number for the clock exchange)
    sent     float64  the sender's clock at sending, on the common time base (s)
    width    uint32   the payload's length: float64 values (a HELLO: bytes of JSON)

then the payload, then the tag: 16 bytes of keyed BLAKE2b under the pair's key over all
that comes before it (:mod:`.auth`). A data packet's payload is laid out by the sending
half's ``sends`` (the receiving half's ``receives``, checked equal when the loop is
built). :func:`decode` refuses a datagram whose tag, magic, version, kind or width does
not match with :class:`Dropped`, naming the cause; nothing of it is handed on.

The transport is plain UDP (one datagram per packet, no connection, no queue): a late
packet is worth less than the next one, so nothing is retransmitted and the receiver
keeps the newest by stamp (see :mod:`teledelay.live.channel`). A station's socket is
connected to its peer: the kernel delivers only datagrams from the peer's address.
"""

import errno
import os
import platform
import socket
import struct
import sys
import time
from typing import NamedTuple

import numpy as np

from .auth import NO_KEY, TAG_SIZE, check, sign

__all__ = ["MAGIC", "WIRE_VERSION", "DATA", "SYNC_REQUEST", "SYNC_REPLY", "BYE", "HELLO",
           "MASTER", "SLAVE", "ROLES", "HEADER", "Packet", "Dropped", "encode", "decode",
           "parse_address", "Endpoint", "NoPeer"]

MAGIC = b"TDLV"
WIRE_VERSION = 2
DATA, SYNC_REQUEST, SYNC_REPLY, BYE, HELLO = 1, 2, 3, 4, 5
MASTER, SLAVE = 0, 1
ROLES = {"master": MASTER, "slave": SLAVE}
HEADER = struct.Struct("<4sBBBxQqdI")
_KINDS = (DATA, SYNC_REQUEST, SYNC_REPLY, BYE, HELLO)
MAX_DATAGRAM = 65507
# the kernel's receive time stamp of each datagram (Linux SO_TIMESTAMPNS, the generic
# value, not exposed by the socket module): the network latency is measured to the
# datagram's arrival, not to the sample that reads it
_LINUX = sys.platform.startswith("linux") and platform.machine() in (
    "x86_64", "aarch64", "arm64", "i686", "armv7l")
_SO_TIMESTAMPNS = 35 if _LINUX else None
_TIMESPEC = struct.Struct("@qq")


class Packet(NamedTuple):
    """A datagram that checked: its header's fields and its payload (float64 values, or
    the bytes of a HELLO)."""

    kind: int
    role: int
    session: int
    index: int
    sent: float
    payload: object


class NoPeer(ValueError):
    """``peer`` is an address no station can be at (the kernel refused to connect the
    socket to it: a broadcast address of a subnet)."""


class Dropped(Exception):
    """A datagram refused, with its ``cause`` (``"auth"``, ``"malformed"``)."""

    def __init__(self, cause, why=""):
        super().__init__(f"{cause}: {why}" if why else cause)
        self.cause = cause


def encode(kind, index, sent, payload, key=NO_KEY, role=MASTER, session=0):
    """The bytes of one packet, signed with ``key``: ``payload`` a float64 vector, or
    ``bytes`` for a HELLO."""
    if kind == HELLO:
        body = bytes(payload)
        width = len(body)
    else:
        p = np.ascontiguousarray(payload, dtype="<f8")
        body, width = p.tobytes(), p.size
    data = HEADER.pack(MAGIC, WIRE_VERSION, kind, role, session, int(index), float(sent),
                       width) + body
    return data + sign(key, data)


def decode(data, key=NO_KEY):
    """The :class:`Packet` of a datagram signed with ``key``; :class:`Dropped` otherwise.

    The tag is checked first: nothing of a datagram that does not carry it is read.
    """
    if len(data) < HEADER.size + TAG_SIZE:
        raise Dropped("malformed", f"{len(data)} bytes, shorter than a packet")
    if not check(key, data):
        raise Dropped("auth", "the tag does not check")
    magic, version, kind, role, session, index, sent, width = HEADER.unpack_from(data)
    if magic != MAGIC or version != WIRE_VERSION or kind not in _KINDS or role > SLAVE:
        raise Dropped("malformed", "not a packet of this version")
    body = len(data) - HEADER.size - TAG_SIZE
    if body != (width if kind == HELLO else 8 * width):
        raise Dropped("malformed", "the width does not match the datagram")
    if kind == HELLO:
        payload = bytes(data[HEADER.size:HEADER.size + width])
    else:
        payload = np.frombuffer(data, dtype="<f8", count=width, offset=HEADER.size)
    return Packet(kind, role, session, index, sent, payload)


def parse_address(text, what):
    """``HOST:PORT`` as ``(host, port)``; ``ValueError`` naming ``what`` otherwise."""
    host, sep, port = str(text).rpartition(":")
    if not sep or not host:
        raise ValueError(f"{what}: expected HOST:PORT, got {text!r}")
    host = host.strip("[]")
    try:
        number = int(port)
    except ValueError:
        raise ValueError(f"{what}: port {port!r} is not a number") from None
    if not 0 <= number <= 65535:
        raise ValueError(f"{what}: port {number} is out of range 0..65535")
    return host, number


class Endpoint:
    """A non-blocking UDP socket bound to ``listen`` and connected to ``peer``: the
    kernel hands it datagrams from ``peer`` only (from anywhere else they are dropped
    before any of this station's work). :class:`NoPeer` when ``peer`` is a broadcast
    address; ``OSError`` when an address cannot be had."""

    def __init__(self, listen, peer):
        family = socket.AF_INET6 if ":" in listen[0] else socket.AF_INET
        self.sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
        except OSError:
            pass
        try:
            self.sock.bind(listen)
            self.sock.setblocking(False)
            self.peer = peer
            try:
                self.sock.connect(peer)
            except PermissionError:  # connect(2) refuses a broadcast address: EACCES
                raise NoPeer(f"{peer[0]} is a broadcast address, not one station's") from None
        except BaseException:
            self.sock.close()
            raise
        self.peer_address = self.sock.getpeername()[:2]
        self._overflow_last = 0  # the kernel's drop count when last read (the socket closed)
        self.send_errors = 0
        self.kernel_stamps = False
        if _SO_TIMESTAMPNS is not None:
            try:
                self.sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
                self.kernel_stamps = True
            except OSError:
                pass

    def send(self, data):
        """Send one datagram to the peer; a refused or failed send is counted, never
        raised."""
        try:
            self.sock.send(data)
            return True
        except OSError:
            self.send_errors += 1
            return False

    def receive(self):
        """The next datagram waiting, or ``None`` (never blocks)."""
        got = self.receive_stamped()
        return None if got is None else got[0]

    def receive_stamped(self):
        """``(datagram, arrival, source)`` of the next datagram waiting, or ``None``:
        ``arrival`` on the monotonic clock, from the kernel's stamp where there is one
        and it is plausible (within the second before the read: the stamp is on the
        wall clock, which may be stepped), else the read's own instant; ``source`` the
        sender's ``(host, port)``."""
        while True:
            try:
                data, anc, _, source = self.sock.recvmsg(MAX_DATAGRAM, 64)
            except BlockingIOError:
                return None
            except OSError as exc:  # an ICMP error reported on the socket: skip it
                if exc.errno in (errno.ECONNREFUSED, errno.EHOSTUNREACH, errno.ENETUNREACH):
                    continue
                return None
            arrival = None
            for level, kind, raw in anc:
                if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS and \
                        len(raw) >= _TIMESPEC.size:
                    sec, nsec = _TIMESPEC.unpack_from(raw)
                    arrival = sec + nsec * 1e-9 - time.time()  # s before now, wall clock
            read_at = time.monotonic()
            # the kernel's stamp is on the wall clock, which may be stepped (NTP, an
            # operator): kept only when it says the datagram came within the last second
            if arrival is not None and -1.0 <= arrival <= 1e-3:
                arrival += read_at
            else:
                arrival = read_at
            source = None if source is None else source[:2]
            return data, arrival, source

    def kernel_drops(self):
        """Datagrams the kernel dropped for this socket, its buffer full: the ``drops`` of
        its line in ``/proc/net/udp`` (Linux; 0 elsewhere). Read now; once the socket is
        closed, the count read last."""
        try:
            inode = str(os.fstat(self.sock.fileno()).st_ino)
        except OSError:
            return self._overflow_last
        for table in ("/proc/net/udp", "/proc/net/udp6"):
            try:
                with open(table) as fh:
                    for line in fh:
                        fields = line.split()
                        if len(fields) > 12 and fields[9] == inode:
                            self._overflow_last = int(fields[-1])
                            return self._overflow_last
            except (OSError, ValueError):
                continue
        return self._overflow_last

    def wait_readable(self, timeout):
        """True when a datagram is waiting, after up to ``timeout`` s."""
        import select

        ready, _, _ = select.select([self.sock], [], [], max(timeout, 0.0))
        return bool(ready)

    def close(self):
        self.sock.close()

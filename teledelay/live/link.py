"""A station's authenticated link to its peer: what it sends, and what it accepts.

Every datagram that reaches the station is checked in this order, and one that fails
is dropped and counted by its cause (``loop.json``'s ``dropped``):

``source``
    sent from another address than ``--peer`` (a station's socket is connected to its
    peer, so on Linux the kernel drops these before the station sees them);
``auth``
    its tag does not check under the pair's key (a stranger, or a changed datagram);
``malformed``
    not a packet of this wire's version, a width that does not match, or (checked by
    the station) a payload with a non-finite value or one beyond the receiving half's
    envelope (:mod:`teledelay.controllers.bounds`), or an index outside the run;
``session``
    the wrong role, or a session other than the one the pair agreed (:mod:`.pairing`);
``replay``
    a data packet whose index is not fresh: seen before, or older than the replay
    window (:class:`.auth.ReplayWindow`);
``stale``
    a data packet stamped ahead of this station's clock by more than the clock
    exchange's uncertainty, or with an index the peer cannot have sent yet; a clock
    reply that cannot be one (see :mod:`.clock`);
``flood``
    datagrams the kernel dropped because the socket's buffer was full (Linux), while
    the station reads at most :data:`MAX_PER_SAMPLE` datagrams per sample.
"""

from .wire import HELLO, ROLES, Dropped, decode, encode

__all__ = ["Link", "CAUSES", "MAX_PER_SAMPLE", "REFUSED"]

CAUSES = ("source", "auth", "session", "replay", "stale", "malformed", "flood")
# datagrams a station reads per sample at most, refused ones included (the peer sends
# one): the rest waits in the kernel for the next sample, or is dropped by it when its
# buffer is full
MAX_PER_SAMPLE = 32
REFUSED = ()  # what :meth:`Link.receive` gives for a datagram it refused


class Link:
    """The station ``side``'s end of the link over ``endpoint``, signed with ``key``.

    ``session`` is None until the pair has agreed one; then every packet sent carries
    it and only packets that carry it are accepted.
    """

    def __init__(self, endpoint, key, side):
        self.endpoint = endpoint
        self.key = bytes(key)
        self.role = ROLES[side]
        self.peer_role = 1 - self.role
        self.session = None
        self._dropped = dict.fromkeys(CAUSES, 0)

    def send(self, kind, index, sent, payload, session=None):
        """Sign and send one packet (``session``: this one's, before the pair's is fixed)."""
        s = self.session if session is None else session
        return self.endpoint.send(encode(kind, index, sent, payload, self.key, self.role,
                                         0 if s is None else s))

    def drop(self, cause):
        self._dropped[cause] += 1

    @property
    def dropped(self):
        """``{cause: count}`` so far (``flood`` the kernel's count)."""
        return dict(self._dropped, flood=int(self.endpoint.kernel_drops()))

    def receive(self):
        """``(packet, arrival)`` of the next datagram waiting if it checks;
        :data:`REFUSED` if it does not (counted by cause); None when none is waiting.
        Never blocks, and reads one datagram at most: a caller bounds its work by the
        datagrams it reads, refused ones included."""
        got = self.endpoint.receive_stamped()
        if got is None:
            return None
        data, arrival, source = got
        if source is not None and tuple(source) != self.endpoint.peer_address:
            self.drop("source")
            return REFUSED
        try:
            packet = decode(data, self.key)
        except Dropped as exc:
            self.drop(exc.cause)
            return REFUSED
        # a HELLO is let through whatever role it names: pairing says what is wrong
        if packet.kind != HELLO and (packet.role != self.peer_role or (
                self.session is not None and packet.session != self.session)):
            self.drop("session")
            return REFUSED
        return packet, arrival

    def wait(self, timeout):
        """True when a datagram is waiting, after up to ``timeout`` s."""
        return self.endpoint.wait_readable(timeout)

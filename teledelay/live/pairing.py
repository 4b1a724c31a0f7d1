"""Two stations agree before they start: what each one is, and the session they share.

Before the clock exchange (:mod:`.clock`) the slave sends a HELLO: its nonce (a random
64-bit number) and its announcement, and the master answers with its own, which echoes
the slave's nonce. An announcement says what a station is and runs
(:func:`announcement`): its role, the wire's version, the controller, each packet's
layout, the sample period, and the whole resolved scenario (the channel, the arms, the
wall, the hand: everything that must be the same on both sides for the loop to be the
one the scenario describes). Each side compares the other's with its own
(:func:`differences`) and refuses a mismatch in one line naming what differs, as the
capability exchange of the haptic codecs' standard (IEEE 1918.1.1) has the two ends of
a haptic session agree on what they exchange before any of it flows.

Each station announces itself unasked, with a fresh nonce, and answers an unasked HELLO
with its own announcement echoing that HELLO's nonce. Only an answer to this station's
own nonce is fresh, and only a fresh announcement is compared: an unasked one may be a
replay from an earlier session with the same key, or this station's own sent back, and
must not end an honest run (it is answered, and nothing more).

The session is :func:`session_id` of the two nonces: every later packet carries it, so
a packet of an earlier session (replayed, or a station left over from another run with
the same key) is dropped. The master fixes the session only when a clock request
carries it: the slave has then seen the master's fresh nonce, so that an old HELLO,
replayed, starts nothing.
"""

import hashlib
import json
import secrets

from .wire import WIRE_VERSION

__all__ = ["announcement", "encode_announcement", "decode_announcement", "differences",
           "new_nonce", "session_id", "PairingError", "MAX_ANNOUNCEMENT"]

MAX_ANNOUNCEMENT = 60000  # bytes: one datagram


class PairingError(ValueError):
    """The two stations do not make one loop: the line says what differs."""


def announcement(side, scenario, half, dt):
    """What a station announces: ``{"role", "wire", "controller", "sends", "receives",
    "dt", "scenario"}``, plain JSON values."""
    return {"role": side, "wire": WIRE_VERSION,
            "controller": scenario["controller"]["name"],
            "sends": [[k, int(v)] for k, v in half.sends.items()],
            "receives": [[k, int(v)] for k, v in half.receives.items()],
            "dt": float(dt),
            "scenario": json.loads(json.dumps(scenario, sort_keys=True, default=str))}


def encode_announcement(ann, nonce, echo=None):
    """The bytes of a HELLO's payload (``echo``: the nonce answered, the master's)."""
    body = dict(ann, nonce=int(nonce), **({} if echo is None else {"echo": int(echo)}))
    data = json.dumps(body, sort_keys=True, separators=(",", ":")).encode()
    if len(data) > MAX_ANNOUNCEMENT:
        raise ValueError(f"the announcement is {len(data)} bytes, more than one datagram")
    return data


def decode_announcement(packet):
    """A HELLO packet's announcement as a dict, or None when it is not one (its nonce
    must be the one its header carries)."""
    try:
        body = json.loads(bytes(packet.payload).decode())
    except (UnicodeDecodeError, ValueError, RecursionError):
        return None
    if not isinstance(body, dict) or any(not isinstance(body.get(k), t)
                                         for k, t in _FIELDS.items()):
        return None
    if body["nonce"] != packet.session or body["role"] not in ("master", "slave") or \
            not isinstance(body.get("echo", 0), int) or not _depth_at_most(
                body["scenario"], 6):
        return None
    for fields in (body["sends"], body["receives"]):
        if not all(isinstance(f, list) and len(f) == 2 and isinstance(f[0], str)
                   and isinstance(f[1], int) for f in fields):
            return None
    return body


# an announcement's fields and their JSON types
_FIELDS = {"role": str, "wire": int, "controller": str, "sends": list, "receives": list,
           "dt": (int, float), "scenario": dict, "nonce": int}


def _depth_at_most(value, limit):
    """Whether ``value`` nests dicts and lists at most ``limit`` deep (a scenario: 3)."""
    level = [value]
    for _ in range(limit + 1):
        level = [v for x in level if isinstance(x, (dict, list))
                 for v in (x.values() if isinstance(x, dict) else x)]
        if not level:
            return True
    return False


def _flat(value, prefix=""):
    if isinstance(value, dict):
        out = {}
        for k, v in value.items():
            out.update(_flat(v, f"{prefix}{k}."))
        return out
    return {prefix[:-1]: value}


def differences(mine, theirs):
    """What differs between this station's announcement and the peer's, as short
    phrases (empty: they make one loop). The roles must differ, all else be equal."""
    out = []
    if mine["role"] == theirs["role"]:
        out.append(f"both stations are the {mine['role']}")
    for key in ("wire", "controller", "dt"):
        if mine[key] != theirs[key]:
            out.append(f"{key} {mine[key]!r} here, {theirs[key]!r} at the peer")
    # this side's packet is the other's received one
    if mine["sends"] != theirs["receives"]:
        out.append(f"the packet this {mine['role']} sends ({_layout(mine['sends'])}) is not "
                   f"the one the peer expects ({_layout(theirs['receives'])})")
    if mine["receives"] != theirs["sends"]:
        out.append(f"the packet this {mine['role']} expects ({_layout(mine['receives'])}) is "
                   f"not the one the peer sends ({_layout(theirs['sends'])})")
    a, b = _flat(mine["scenario"]), _flat(theirs["scenario"])
    for key in sorted(set(a) | set(b)):
        if a.get(key) != b.get(key):
            out.append(f"{key} {a.get(key)!r} here, {b.get(key)!r} at the peer")
    return out


def _layout(fields):
    return ", ".join(f"{k} {w}" for k, w in fields) or "nothing"


def new_nonce():
    """A random nonce, 64 bits, never 0."""
    return secrets.randbits(64) or 1


def session_id(master_nonce, slave_nonce):
    """The session of a pair, from the master's and the slave's nonces (64 bits)."""
    digest = hashlib.sha256(b"teledelay session" + int(master_nonce).to_bytes(8, "little")
                            + int(slave_nonce).to_bytes(8, "little")).digest()
    return int.from_bytes(digest[:8], "little") or 1

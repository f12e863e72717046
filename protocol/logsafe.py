"""What a peer sends, made fit for a log line; peers named without their routing ids.

A log is read by people and parsed by tools, one record per line. Text that a
peer chose — a hello's ``client`` string, an op name, a value quoted in an
error message, a tag — would otherwise reach it verbatim: a newline in it
forges a record of its own, terminal escapes rewrite what an operator sees,
and a string of a megabyte (the header limit allows one) floods the log with
every request. :func:`printable` escapes every character that is not
printable (``str.isprintable``: control and format characters, separators
other than the space) and keeps at most ``limit`` characters, saying how long
the text was. Every log call in :mod:`railcosim.protocol` that carries peer
text goes through it.

Routing ids are not logged either: a peer that learns the session owner's
routing id from a log could connect with it (PROTOCOL.md §2, §9).
:func:`peer_label` names a peer by a keyed hash of its routing id instead,
stable within the process (one label per peer, so an operator can follow a
master through the log) and useless outside it: the key is random per process
and never leaves it.
"""

from __future__ import annotations

import hashlib
import secrets

__all__ = ["LOG_TEXT_LIMIT", "peer_label", "printable"]

#: Characters of peer text one log record keeps.
LOG_TEXT_LIMIT = 200

_LABEL_KEY = secrets.token_bytes(16)


def _escape(ch: str) -> str:
    code = ord(ch)
    if code < 0x100:
        return f"\\x{code:02x}"
    if code < 0x10000:
        return f"\\u{code:04x}"
    return f"\\U{code:08x}"


def printable(text: object, limit: int = LOG_TEXT_LIMIT) -> str:
    """``text`` on one line: non-printable characters escaped (``\\n`` as ``\\x0a``), at
    most ``limit`` characters of it, then ``...[N chars]`` when it was longer.

    Anything but a str is logged by its type alone: the repr of a peer's nested map is
    as long as the peer likes, and the type says what was wrong with it.
    """
    if not isinstance(text, str):
        return f"<{type(text).__name__}>"
    if len(text) <= limit and text.isprintable():
        return text  # every well-behaved peer: no copy
    # Each character becomes at least one: the first `limit` characters are all that
    # can be shown, however long the text.
    head = "".join(ch if ch.isprintable() else _escape(ch) for ch in text[:limit])
    if len(head) > limit:
        head = head[:limit]
    if len(head) < len(text):
        head += f"...[{len(text)} chars]"
    return head


def peer_label(routing_id: bytes) -> str:
    """A short name for the peer with ``routing_id``, for logs: 8 hex digits of a keyed
    hash, the same for the same peer in this process, unrelated to the id itself."""
    return hashlib.blake2b(routing_id, digest_size=4, key=_LABEL_KEY).hexdigest()

"""Authenticated step messages: the graph's key, HMAC-SHA256 tags, and a message's pairing
with its tag. Free of rclpy; :mod:`acrl_sim.node_base` puts it on the graph.

Every message of a step topic that acrl nodes read (the pose or state, the rewards, lambda,
the action) carries a tag. Our own ``acrl_interfaces/StepValues`` carries it inside, in its
last field ``tag`` (:func:`sign_inline`, :func:`check_inline`): one DDS message a step
message. A standard message (PoseStamped, Odometry, Vector3Stamped, ...) has no field for it
and stays unchanged for other software; its tag travels on the topic's companion
``<topic>/auth``
(``acrl_interfaces/StepAuth``: the stamp of the message it authenticates, the run, the tag),
sent just before it, and our readers pair the two (:class:`TagMatcher`). The tag is

    HMAC-SHA256(key, domain 0 topic 0 run stamp_ns bytes)

over the message's serialized bytes exactly as they travel (CDR; for an inline tag, the bytes
before the tag field), its topic, the run it belongs to and its step (as its sim-time stamp,
``step * step_period``); the domain is ``acrl-step-v1`` for a companion's tag and
``acrl-inline-v1`` for an inline one. So a message is accepted only if a holder of the key sent
these very bytes on this topic for this run and step: a forged message, a tag copied to other
bytes, and a valid message replayed on another topic, for another run or as another step are
all refused.

``/clock`` carries no tag: no acrl node reads it (the recorder writes a bag's clock from the
authenticated poses), and the software that does, for its sim time, checks no tags.

What it does not do: it does not hide the data (a reader on the network still sees every
message), and whoever holds the key is trusted. A valid message replayed as itself (same
topic, run and step) authenticates again; the nodes take a step once, so it is counted as a
repeat. A flood can still delay the graph (denial of service is not in scope).

The key is 32 random bytes, hex, in a file of its own: mode 0600, owned by us, opened
without following a symlink. ``run_graph`` and the main job make one per graph; nodes take
its path as ``key_file:=FILE`` or from :data:`KEY_ENV`; ``authenticate:=false`` turns it off
(a foreign driver on a real robot, which cannot sign).

    ros2run acrl_sim key new FILE      # a new key file (an existing FILE is refused)
"""

from __future__ import annotations

import errno
import hmac
import os
import secrets
import stat
import struct
import sys
from collections.abc import Callable
from pathlib import Path

from acrl_sim.topics import STEP_WRITER_HISTORY

#: the environment variable naming the graph's key file (the ``key_file`` parameter wins)
KEY_ENV = "ACRL_KEY_FILE"
KEY_BYTES = 32
TAG_BYTES = 32
AUTH_SUFFIX = "/auth"
_DOMAIN = b"acrl-step-v1\0"
_INLINE_DOMAIN = b"acrl-inline-v1\0"
#: stamps kept per topic (messages awaiting a tag, tags kept for re-sends): a reader that
#: joins late is served a writer's whole history on both topics, in any interleaving; beyond
#: it, the stamp kept longest goes. Candidates per stamp are capped too (then the newcomer goes).
MAX_STAMPS = 2 * STEP_WRITER_HISTORY
MAX_PER_STAMP = 16


class AuthError(ValueError):
    """A key file that cannot be used; the text names the file and the reason."""


def auth_topic(topic: str) -> str:
    """The companion topic that carries the tags of ``topic``'s messages."""
    return topic.rstrip("/") + AUTH_SUFFIX


def new_key_file(path: str | os.PathLike) -> Path:
    """Write a new random key to ``path`` (mode 0600; an existing file or symlink is refused)."""
    path = Path(path)
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o600)
    except FileExistsError:
        raise AuthError(f"{path}: exists already (a key file is never overwritten)") from None
    except OSError as exc:
        raise AuthError(f"{path}: cannot create a key file ({exc.strerror})") from None
    with os.fdopen(fd, "w") as f:
        f.write(secrets.token_hex(KEY_BYTES) + "\n")
    return path


def load_key(path: str | os.PathLike) -> bytes:
    """The key in ``path``; :class:`AuthError` unless it is a regular file of ours, readable
    by us alone, holding 32 bytes in hex."""
    path = Path(path)
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC)
    except OSError as exc:
        why = "a symlink (refused, not followed)" if exc.errno == errno.ELOOP else exc.strerror
        raise AuthError(f"key file {path}: {why}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise AuthError(f"key file {path}: not a regular file")
        if st.st_uid != os.geteuid():
            raise AuthError(f"key file {path}: owned by uid {st.st_uid}, not by us")
        if st.st_mode & 0o077:
            raise AuthError(
                f"key file {path}: mode {stat.S_IMODE(st.st_mode):04o}, must be 0600 (chmod 600)"
            )
        text = os.read(fd, 4 * KEY_BYTES).decode("ascii", "replace").strip()
    finally:
        os.close(fd)
    try:
        key = bytes.fromhex(text)
    except ValueError:
        key = b""
    if len(key) != KEY_BYTES:
        raise AuthError(
            f"key file {path}: not {KEY_BYTES} bytes in hex (make one: ros2run acrl_sim key new F)"
        )
    return key


class Authenticator:
    """Tags and checks step messages with one graph's key."""

    def __init__(self, key: bytes) -> None:
        if len(key) != KEY_BYTES:
            raise AuthError(f"a graph key is {KEY_BYTES} bytes, got {len(key)}")
        self._key = key

    def tag(
        self, topic: str, run: int, stamp_ns: int, payload: bytes, domain: bytes = _DOMAIN
    ) -> bytes:
        head = domain + topic.encode() + b"\0" + struct.pack("<QQ", run, stamp_ns)
        return hmac.digest(self._key, head + payload, "sha256")

    def check(self, topic: str, run: int, stamp_ns: int, payload: bytes, tag: bytes) -> bool:
        return hmac.compare_digest(self.tag(topic, run, stamp_ns, payload), bytes(tag))

    def mac(self, record: bytes) -> bytes:
        """A MAC of a file record (the dual updater's state) under the same key."""
        return hmac.digest(self._key, b"acrl-file-v1\0" + record, "sha256")


def load_authenticator(key_file: str, authenticate: bool = True) -> Authenticator | None:
    """The authenticator of ``key_file`` (or of :data:`KEY_ENV` when it is empty); None when
    ``authenticate`` is off. :class:`AuthError` when it is on and no usable key is named."""
    if not authenticate:
        return None
    key_file = key_file or os.environ.get(KEY_ENV, "")
    if not key_file:
        raise AuthError(
            f"no graph key: pass key_file:=FILE or set {KEY_ENV} (make one: ros2run acrl_sim key "
            "new FILE), or turn authentication off with authenticate:=false"
        )
    return Authenticator(load_key(key_file))


def cdr_stamp_ns(raw: bytes) -> int | None:
    """The stamp that every step message starts with (a ``std_msgs/Header`` or the Clock's
    ``builtin_interfaces/Time``), read from its little-endian CDR bytes; None if it has none."""
    if len(raw) < 12 or raw[:2] != b"\x00\x01":
        return None
    sec, nanosec = struct.unpack_from("<iI", raw, 4)
    if sec < 0 or nanosec >= 1_000_000_000:
        return None
    return sec * 1_000_000_000 + nanosec


#: the tag field of a ``StepValues`` as CDR: an empty one, and the length of a full one
_EMPTY_TAG = b"\x00\x00\x00\x00"
_FULL_TAG = struct.pack("<I", TAG_BYTES)


def _values_layout(raw: bytes) -> tuple[int, int] | None:
    """(the run, the offset of the tag field) of a serialized ``StepValues``, parsed forward
    field by field (header, run, step, names, values); None unless its bytes hold them all."""

    def align(at: int, n: int) -> int:  # CDR aligns from the end of the encapsulation header
        return at + (-(at - 4) % n)

    try:
        (n,) = struct.unpack_from("<I", raw, 12)  # frame_id, after the stamp
        at = align(16 + n, 8)
        run, _step = struct.unpack_from("<QQ", raw, at)
        at += 16
        (k,) = struct.unpack_from("<I", raw, at)
        at += 4
        for _ in range(k):  # the names
            (n,) = struct.unpack_from("<I", raw, align(at, 4))
            at = align(at, 4) + 4 + n
        at = align(at, 4)
        (k,) = struct.unpack_from("<I", raw, at)
        at += 4
        if k:
            at = align(at, 8) + 8 * k
        at = align(at, 4)
    except struct.error:
        return None
    return (run, at) if at + 4 <= len(raw) else None


def _body(raw: bytes) -> tuple[int, bytes] | None:
    """(the run, the bytes before the tag field) of a serialized ``StepValues``: its fields in
    order, then an empty tag or a full one, and nothing else; None unless it is one."""
    layout = _values_layout(raw)
    if layout is None:
        return None
    run, at = layout
    tag = raw[at : at + 4]
    if (tag == _EMPTY_TAG and len(raw) == at + 4) or (
        tag == _FULL_TAG and len(raw) == at + 4 + TAG_BYTES
    ):
        return run, raw[:at]
    return None


def untagged(raw: bytes) -> bytes | None:
    """A serialized ``StepValues`` without its tag field (the bytes a tag covers), or None
    unless it is one."""
    body = _body(raw)
    return None if body is None else body[1]


def with_empty_tag(raw: bytes) -> bytes | None:
    """A serialized ``StepValues`` with its tag emptied (how bags hold them); None as above."""
    body = untagged(raw)
    return None if body is None else body + _EMPTY_TAG


def sign_inline(auth: Authenticator, topic: str, raw: bytes) -> bytes:
    """``raw`` (a serialized ``StepValues``, its tag empty or full) with its tag set for
    ``topic``: the message's run and stamp are in the tag."""
    body, stamp = _body(raw), cdr_stamp_ns(raw)
    if body is None or stamp is None:
        raise ValueError(f"{topic}: not a serialized StepValues, so it cannot be tagged")
    run, body = body
    return body + _FULL_TAG + auth.tag(topic, run, stamp, body, _INLINE_DOMAIN)


def check_inline(auth: Authenticator, topic: str, raw: bytes) -> tuple[int | None, str]:
    """(the run, "") of a ``StepValues`` whose own tag authenticates it on ``topic``, else
    (None, why not)."""
    layout, stamp = _values_layout(raw), cdr_stamp_ns(raw)
    if layout is None or stamp is None:
        return None, "not a StepValues"
    run, at = layout
    if raw[at : at + 4] != _FULL_TAG or len(raw) != at + 4 + TAG_BYTES:
        return None, "no tag"
    expected = auth.tag(topic, run, stamp, raw[:at], _INLINE_DOMAIN)
    if not hmac.compare_digest(expected, raw[at + 4 :]):
        return None, "a tag that does not authenticate it"
    return run, ""


#: ``acrl_interfaces/StepAuth`` in little-endian CDR, as rclpy serializes it (checked by the
#: tests): the encapsulation header; the stamp; an empty frame_id (length 1, its NUL, padding
#: to 8); the run; the tag's length and bytes. Built and read with ``struct``: a tag costs no
#: Python message object on either side.
_AUTH_CDR = struct.Struct(f"<4siI5s3xQI{TAG_BYTES}s")
_CDR_LE = b"\x00\x01\x00\x00"
_EMPTY_STRING = b"\x01\x00\x00\x00\x00"


def encode_auth(stamp_ns: int, run: int, tag: bytes) -> bytes:
    """The serialized ``StepAuth`` of a message of ``stamp_ns`` in ``run``."""
    sec, nanosec = divmod(stamp_ns, 1_000_000_000)
    return _AUTH_CDR.pack(_CDR_LE, sec, nanosec, _EMPTY_STRING, run, TAG_BYTES, tag)


def decode_auth(raw: bytes) -> tuple[int, int, bytes] | None:
    """(stamp_ns, run, tag) of a serialized ``StepAuth``; None unless it is one of ours."""
    if len(raw) != _AUTH_CDR.size:
        return None
    head, sec, nanosec, frame, run, n, tag = _AUTH_CDR.unpack(raw)
    if head[:2] != _CDR_LE[:2] or frame != _EMPTY_STRING or n != TAG_BYTES or sec < 0:
        return None
    if nanosec >= 1_000_000_000:
        return None
    return sec * 1_000_000_000 + nanosec, run, tag


class TagMatcher:
    """Pairs one topic's messages with their tags by stamp and yields the authenticated ones.

    Either may come first (they travel on two topics). A message is held until a tag for its
    stamp authenticates it; a tag is kept after use, so a lock-step re-send authenticates
    again. What never authenticates is dropped once a later stamp authenticates, when its
    stamp is pushed out (more than :data:`MAX_STAMPS` stamps pending) or at :meth:`flush`,
    and reported through ``on_drop`` (kind, reason): ``unauthenticated`` for a message,
    ``unmatched_tag`` for a tag."""

    def __init__(
        self, auth: Authenticator, topic: str, on_drop: Callable[[str, str], None]
    ) -> None:
        self.auth, self.topic, self.on_drop = auth, topic, on_drop
        self.messages: dict[int, list[bytes]] = {}
        self.tags: dict[int, list[tuple[int, bytes, bool]]] = {}  # (run, tag, used)

    def message(self, raw: bytes) -> list[tuple[int, bytes]]:
        stamp = cdr_stamp_ns(raw)
        if stamp is None:
            self.on_drop("unauthenticated", "a message without a stamp")
            return []
        tags = self.tags.get(stamp, [])
        for i, (run, tag, _used) in enumerate(tags):
            if self.auth.check(self.topic, run, stamp, raw, tag):
                tags[i] = (run, tag, True)
                self._settle(stamp)
                return [(run, raw)]
        held = self.messages.setdefault(stamp, [])
        if len(held) >= MAX_PER_STAMP:
            self.on_drop("unauthenticated", f"over {MAX_PER_STAMP} messages wait for one stamp")
            return []
        held.append(raw)
        self._prune(self.messages, "unauthenticated")
        return []

    def tag(self, stamp: int, run: int, tag: bytes) -> list[tuple[int, bytes]]:
        if len(tag) != TAG_BYTES:
            self.on_drop("unmatched_tag", f"a tag of {len(tag)} bytes")
            return []
        out, held, used = [], self.messages.get(stamp, []), False
        for raw in list(held):
            if self.auth.check(self.topic, run, stamp, raw, tag):
                held.remove(raw)
                out.append((run, raw))
                used = True
        if not held:
            self.messages.pop(stamp, None)
        kept = self.tags.setdefault(stamp, [])
        for i, (r, t, was_used) in enumerate(kept):
            if t == tag and r == run:  # the same tag again: a lock-step re-send
                kept[i] = (r, t, was_used or used)
                break
        else:
            if len(kept) < MAX_PER_STAMP:
                kept.append((run, bytes(tag), used))
                self._prune(self.tags, "unmatched_tag")
            elif not used:
                self.on_drop("unmatched_tag", f"over {MAX_PER_STAMP} tags for one stamp")
        if used:
            self._settle(stamp)
        return out

    def _settle(self, stamp: int) -> None:
        """A message of ``stamp`` is authenticated: what waits at an earlier stamp never will
        be. A writer sends a tag before its message and its steps in order, so an earlier
        message's tag came already; the tags kept for re-sends of earlier steps are done."""
        for table, kind in ((self.messages, "unauthenticated"), (self.tags, "unmatched_tag")):
            for earlier in [s for s in table if s < stamp]:
                self._drop_stamp(table, earlier, kind)

    def _prune(self, table: dict, kind: str) -> None:
        while len(table) > MAX_STAMPS:
            self._drop_stamp(table, next(iter(table)), kind)  # the one kept longest

    def _drop_stamp(self, table: dict, stamp: int, kind: str) -> None:
        for item in table.pop(stamp):
            if kind == "unauthenticated":
                self.on_drop(kind, f"no valid tag for the message of stamp {stamp} ns")
            elif not item[2]:
                self.on_drop(kind, f"a tag of stamp {stamp} ns authenticated no message")

    def flush(self) -> None:
        """Drop (and report) everything pending: the node is stopping."""
        for stamp in list(self.messages):
            self._drop_stamp(self.messages, stamp, "unauthenticated")
        for stamp in list(self.tags):
            self._drop_stamp(self.tags, stamp, "unmatched_tag")


def main(argv: list[str] | None = None) -> int:
    """``ros2run acrl_sim key new FILE``: make a graph key file."""
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 2 or argv[0] != "new":
        print("usage: ros2run acrl_sim key new FILE   (a new 0600 key file)", file=sys.stderr)
        return 2
    try:
        print(new_key_file(argv[1]))
    except AuthError as exc:
        print(f"key: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The run key: every message and query of a run signed by the processes that hold it.

On a bus without credentials anyone who reaches a run's endpoint can publish on its keys, copy
another session's HLC timestamp id, or answer a query first. The run key closes that for the
processes of one run: a 32-byte secret that ``sff run`` draws afresh for each run and hands to
its children in the environment (``SFF_RUN_KEY``, hex; never on a command line, never on disk),
and that ``sff plant`` / ``sff agent`` on other machines read from ``--run-key-file``.

A keyed process signs every put and every query and reply with a keyed BLAKE2b MAC (16 bytes),
carried in the sample's attachment, and takes in only what carries a valid one: an unsigned or
wrongly signed message is rejected (counted under its kind, as every rejected message is) before
it is decoded; a query without one gets no answer; a reply without one is ignored.

Every MAC binds the run *instance*: a 16-byte nonce the plant draws when it starts and hands to
each agent in its signed answer to the agent's scenario query. A message, Stop, checkpoint or
reply recorded from another run with the same run id and key file fails the MAC. A query carries
a fresh 16-byte challenge of the querier's and the MAC of its reply covers it, so a recorded
reply cannot answer a later query. Replays of a message within one instance are the validation's
business (a step or sequence number already seen is rejected).

Read-only observers (``sff watch``) need no key: the plant answers the ``scenario`` and ``live``
queries of anyone, signed, and publishes progress. Without a key (``sff plant`` or ``sff agent``
given none) nothing is signed or checked; a keyed process refuses the unkeyed one's messages, so
a run is keyed throughout or not at all.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

# hashlib and hmac would load OpenSSL's libcrypto into every agent (3.6 MB of RSS each, 0.4 GB for a
# 100-follower swarm) for two functions CPython builds in: BLAKE2 and the constant-time compare.
try:
    from _blake2 import blake2b
except ImportError:  # an interpreter without the built-in module
    from hashlib import blake2b
from _operator import _compare_digest as compare_digest

log = logging.getLogger(__name__)

ENV = "SFF_RUN_KEY"
NONCE_ENV = "SFF_RUN_NONCE"  # the launcher's choice of the plant's instance nonce (hex), for its own checks
KEY_BYTES = 32
MAC_BYTES = 16
NONCE_BYTES = CHALLENGE_BYTES = 16
NO_NONCE = bytes(NONCE_BYTES)
# Domains: a message's MAC cannot pass for a query's or a reply's, nor the other way round.
MESSAGE, QUERY, REPLY = b"m", b"q", b"r"


class RunKeyError(ValueError):
    """A run key that cannot be used (the message names where it came from)."""


def new_nonce() -> bytes:
    """A run instance's nonce, or a query's challenge."""
    return os.urandom(NONCE_BYTES)


def nonce_from_environment() -> bytes | None:
    """The run instance's nonce that ``sff run`` chose for its plant (SFF_RUN_NONCE, hex), so that
    the launcher can check what the plant signs; None when not set (the plant draws its own)."""
    text = os.environ.get(NONCE_ENV)
    if not text:
        return None
    try:
        nonce = bytes.fromhex(text)
    except ValueError:
        nonce = b""
    if len(nonce) != NONCE_BYTES:
        raise RunKeyError(f"{NONCE_ENV}: not a run instance nonce ({NONCE_BYTES * 2} hex digits expected)")
    return nonce


class RunKey:
    """Signs and checks with the run's secret, bound to one run instance (``nonce``); a
    RunKey(None) signs nothing and accepts all."""

    def __init__(self, secret: bytes | None, nonce: bytes = NO_NONCE) -> None:
        if secret is not None and len(secret) < 16:
            raise RunKeyError(f"a run key needs at least 16 bytes, found {len(secret)}")
        if len(nonce) != NONCE_BYTES:
            raise RunKeyError(f"a run instance nonce has {NONCE_BYTES} bytes, found {len(nonce)}")
        self._secret = secret
        self.nonce = nonce
        self._prefixes: dict[tuple[bytes, str], object] = {}  # (domain, key) -> the MAC's state after its prefix

    @property
    def enabled(self) -> bool:
        return self._secret is not None

    def bound(self, nonce: bytes) -> RunKey:
        """The same secret bound to the run instance ``nonce`` (what the plant's scenario reply names)."""
        return RunKey(self._secret, nonce)

    @classmethod
    def generate(cls) -> RunKey:
        return cls(os.urandom(KEY_BYTES))

    @classmethod
    def parse(cls, text: str, where: str) -> RunKey:
        try:
            return cls(bytes.fromhex(text.strip()))
        except (ValueError, RunKeyError) as error:
            raise RunKeyError(f"{where}: not a run key ({KEY_BYTES * 2} hex digits expected): {error}") from None

    @classmethod
    def from_file(cls, path: Path | str) -> RunKey:
        from sff.bus.files import not_a_regular_file

        why = not_a_regular_file(path)
        if why is not None:
            raise RunKeyError(f"--run-key-file {path}: {why}")
        try:
            text = Path(path).read_text(encoding="ascii")
            mode = Path(path).stat().st_mode
        except (OSError, UnicodeDecodeError) as error:
            raise RunKeyError(f"--run-key-file {path}: {getattr(error, 'strerror', None) or error}") from None
        key = cls.parse(text, f"--run-key-file {path}")
        for warning in key.weaknesses(f"--run-key-file {path}", mode):
            log.warning("%s", warning)
        return key

    def weaknesses(self, where: str, mode: int | None = None) -> list[str]:
        """What makes this key (and its file, of permission bits ``mode``) easy to guess or to read."""
        found = []
        if self._secret is not None and len(set(self._secret)) < 8:
            found.append(f"{where}: the key has only {len(set(self._secret))} distinct byte values in {len(self._secret)} "
                         f"(all zeros, a pattern): anyone can guess it; make a random one with `python -c \"import "
                         f"secrets; print(secrets.token_hex(32))\"`")
        if mode is not None and mode & 0o077:
            found.append(f"{where}: readable by others (mode {mode & 0o777:o}): `chmod 600` it - whoever reads it can sign "
                         f"as any process of the run")
        return found

    @classmethod
    def from_environment(cls, path: Path | str | None = None) -> RunKey:
        """The key of --run-key-file, else of SFF_RUN_KEY (set by ``sff run`` for its children), else none."""
        if path is not None:
            return cls.from_file(path)
        text = os.environ.get(ENV)
        return cls.parse(text, ENV) if text else cls(None)

    def environment(self) -> dict[str, str]:
        """What a child process needs in its environment to hold this key."""
        return {ENV: self._secret.hex()} if self._secret is not None else {}

    def write(self, path: Path) -> None:
        """Write the key as hex, readable by its owner only (for ``--run-key-file``)."""
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "w", encoding="ascii") as handle:
            handle.write(self._secret.hex() + "\n")

    def sign(self, key_expr: str, payload: bytes, domain: bytes = MESSAGE, challenge: bytes = b"") -> bytes | None:
        """The MAC of a put (``MESSAGE``), query (``QUERY``, its payload and the querier's challenge)
        or reply (``REPLY``, its payload and the challenge of the query it answers) on key_expr,
        bound to this instance's nonce (None without a key)."""
        if self._secret is None:
            return None
        prefix = self._prefixes.get((domain, key_expr))
        if prefix is None:  # a run has a few keys per follower: each prefix is hashed once
            prefix = blake2b(domain + self.nonce + key_expr.encode() + b"\0", key=self._secret, digest_size=MAC_BYTES)
            if len(self._prefixes) < 10_000:  # bounded whatever keys a foreign peer makes up
                self._prefixes[(domain, key_expr)] = prefix
        mac = prefix.copy()
        if domain != MESSAGE:
            mac.update(challenge.ljust(CHALLENGE_BYTES, b"\0")[:CHALLENGE_BYTES])
        mac.update(payload)
        return mac.digest()

    def check(self, key_expr: str, payload: bytes, mac: bytes | None, domain: bytes = MESSAGE,
              challenge: bytes = b"") -> bool:
        """Whether ``mac`` is this key's MAC of a sample, query or reply (always True without a key)."""
        if self._secret is None:
            return True
        if mac is None or len(mac) != MAC_BYTES:
            return False
        return compare_digest(mac, self.sign(key_expr, payload, domain, challenge))

    # What the processes do with queries and replies, in one place.
    def query_attachment(self, key_expr: str, payload: bytes = b"") -> tuple[bytes, bytes | None]:
        """A fresh challenge and the attachment of a query on key_expr (challenge + MAC; None
        without a key). The reply to it must carry the MAC of that challenge."""
        challenge = new_nonce()
        if self._secret is None:
            return challenge, None
        return challenge, challenge + self.sign(key_expr, payload, QUERY, challenge)

    def allows(self, query, max_bytes: int = 4096) -> bytes | None:
        """The challenge of a zenoh.Query from a holder of the key (its queryable answers only
        those), or None; a query whose payload is over ``max_bytes`` is refused before it is
        copied. Without a key every query is allowed (its challenge, if any, is kept)."""
        attachment = attachment_bytes(query.attachment) or b""
        challenge, mac = attachment[:CHALLENGE_BYTES], attachment[CHALLENGE_BYTES:]
        if query.payload is not None and len(query.payload) > max_bytes:
            return None
        if self._secret is None:
            return challenge
        payload = query.payload.to_bytes() if query.payload is not None else b""
        if len(challenge) != CHALLENGE_BYTES or not self.check(str(query.key_expr), payload, mac, QUERY, challenge):
            return None
        return challenge

    def reply(self, query, key_expr: str, payload: bytes, challenge: bytes) -> None:
        """Answer a zenoh.Query, signed for its challenge."""
        query.reply(key_expr, payload, attachment=self.sign(key_expr, payload, REPLY, challenge))

    def check_reply(self, key_expr: str, payload: bytes, attachment, challenge: bytes) -> bool:
        """Whether a reply's payload (already copied out) carries the key's MAC for ``challenge``."""
        return self.check(key_expr, payload, attachment_bytes(attachment), REPLY, challenge)

    def signed(self, sample, challenge: bytes) -> bool:
        """Whether a reply's zenoh.Sample carries the key's MAC for ``challenge`` (always True
        without a key)."""
        return self.check(str(sample.key_expr), sample.payload.to_bytes(), attachment_bytes(sample.attachment), REPLY,
                          challenge)


def attachment_bytes(attachment) -> bytes | None:
    """A Zenoh attachment (ZBytes or None) as bytes."""
    return attachment.to_bytes() if attachment is not None else None

"""The run key: every message and query of a run signed by the processes that hold it.

On a bus without credentials anyone who reaches a run's endpoint can publish on its keys, copy
another session's HLC timestamp id, or answer a query first. The run key closes that for the
processes of one run: a 32-byte secret that ``sff run`` draws afresh for each run and hands to
its children in the environment (``SFF_RUN_KEY``, hex; never on a command line, never on disk),
and that ``sff plant`` / ``sff agent`` on other machines read from ``--run-key-file``.

A keyed process signs every put and every query and reply with a keyed BLAKE2b MAC (16 bytes) of
the key expression and the payload, carried in the sample's attachment, and takes in only what
carries a valid one: an unsigned or wrongly signed message is rejected (counted under its kind,
as every rejected message is) before it is decoded; a query without one gets no answer; a reply
without one is ignored. Replays of a signed message are the validation's business (a step or
sequence number already seen is rejected). Read-only observers (``sff watch``) need no key: the
plant answers the ``scenario`` and ``live`` queries of anyone, signed, and publishes progress.

Without a key (``sff plant`` or ``sff agent`` given none) nothing is signed or checked; a keyed
process refuses the unkeyed one's messages, so a run is keyed throughout or not at all.
"""

from __future__ import annotations

import os
from pathlib import Path

# hashlib and hmac would load OpenSSL's libcrypto into every agent (3.6 MB of RSS each, 0.4 GB for a
# 100-follower swarm) for two functions CPython builds in: BLAKE2 and the constant-time compare.
try:
    from _blake2 import blake2b
except ImportError:  # an interpreter without the built-in module
    from hashlib import blake2b
from _operator import _compare_digest as compare_digest

ENV = "SFF_RUN_KEY"
KEY_BYTES = 32
MAC_BYTES = 16
# Domains: a message's MAC cannot pass for a query's or a reply's, nor the other way round.
MESSAGE, QUERY, REPLY = b"m", b"q", b"r"


class RunKeyError(ValueError):
    """A run key that cannot be used (the message names where it came from)."""


class RunKey:
    """Signs and checks with the run's secret; a RunKey(None) signs nothing and accepts all."""

    def __init__(self, secret: bytes | None) -> None:
        if secret is not None and len(secret) < 16:
            raise RunKeyError(f"a run key needs at least 16 bytes, found {len(secret)}")
        self._secret = secret
        self._prefixes: dict[tuple[bytes, str], object] = {}  # (domain, key) -> the MAC's state after its prefix

    @property
    def enabled(self) -> bool:
        return self._secret is not None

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
        try:
            text = Path(path).read_text(encoding="ascii")
        except (OSError, UnicodeDecodeError) as error:
            raise RunKeyError(f"--run-key-file {path}: {getattr(error, 'strerror', None) or error}") from None
        return cls.parse(text, f"--run-key-file {path}")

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

    def sign(self, key_expr: str, payload: bytes, domain: bytes = MESSAGE) -> bytes | None:
        """The attachment of a put, query or reply on key_expr (None without a key)."""
        if self._secret is None:
            return None
        prefix = self._prefixes.get((domain, key_expr))
        if prefix is None:  # a run has a few keys per follower: each prefix is hashed once
            prefix = blake2b(domain + key_expr.encode() + b"\0", key=self._secret, digest_size=MAC_BYTES)
            if len(self._prefixes) < 10_000:  # bounded whatever keys a foreign peer makes up
                self._prefixes[(domain, key_expr)] = prefix
        mac = prefix.copy()
        mac.update(payload)
        return mac.digest()

    def check(self, key_expr: str, payload: bytes, attachment: bytes | None, domain: bytes = MESSAGE) -> bool:
        """Whether a sample, query or reply carries this key's MAC (always True without a key)."""
        if self._secret is None:
            return True
        if attachment is None or len(attachment) != MAC_BYTES:
            return False
        return compare_digest(attachment, self.sign(key_expr, payload, domain))

    # What the processes do with queries and replies, in one place.
    def query_attachment(self, key_expr: str) -> bytes | None:
        """The attachment of a query on key_expr (its payload is empty)."""
        return self.sign(key_expr, b"", QUERY)

    def allows(self, query) -> bool:
        """Whether a zenoh.Query comes from a holder of the key (its queryable answers only those)."""
        return self.check(str(query.key_expr), b"", attachment_bytes(query.attachment), QUERY)

    def reply(self, query, key_expr: str, payload: bytes) -> None:
        """Answer a zenoh.Query, signed."""
        query.reply(key_expr, payload, attachment=self.sign(key_expr, payload, REPLY))

    def signed(self, sample) -> bool:
        """Whether a reply's zenoh.Sample carries the key's MAC (always True without a key)."""
        return self.check(str(sample.key_expr), sample.payload.to_bytes(), attachment_bytes(sample.attachment), REPLY)


def attachment_bytes(attachment) -> bytes | None:
    """A Zenoh attachment (ZBytes or None) as bytes."""
    return attachment.to_bytes() if attachment is not None else None

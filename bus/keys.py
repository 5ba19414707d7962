"""Key expressions of one run. Every key of a run lives under ``sff/<run_id>/``."""

from __future__ import annotations

import re
from dataclasses import dataclass

RUN_ID_PATTERN = re.compile(r"^[A-Za-z0-9_-]{1,64}$")
SESSION_ID_PATTERN = re.compile(r"[0-9a-f]{1,32}")  # a Zenoh session id as Zenoh writes it
SESSION_ID_MAX_BYTES = 32


def check_run_id(run_id: str) -> str:
    if not isinstance(run_id, str) or not RUN_ID_PATTERN.fullmatch(run_id):
        raise ValueError(f"run id must be 1-64 characters of A-Z a-z 0-9 _ -, found {run_id!r}")
    return run_id


@dataclass(frozen=True)
class Keys:
    run_id: str

    def __post_init__(self) -> None:
        check_run_id(self.run_id)
        # follower_in runs for every message a process takes in: its prefixes are made once
        object.__setattr__(self, "_kinds", {kind: f"sff/{self.run_id}/{kind}/" for kind in
                                            ("state", "sliding", "control", "checkpoint", "report", "alive/agent")})

    @property
    def prefix(self) -> str:
        return f"sff/{self.run_id}"

    def state(self, follower_id: int) -> str:
        return f"{self.prefix}/state/{follower_id}"

    def sliding(self, sender_id: int) -> str:
        """s_i of follower i, put once per step; each graph neighbour subscribes to it."""
        return f"{self.prefix}/sliding/{sender_id}"

    @property
    def sliding_all(self) -> str:
        return f"{self.prefix}/sliding/*"

    def slidings(self, session_id: str) -> str:
        """The s_i of one step of the followers of the process whose session is this (a Batch), for
        the processes that host their neighbours."""
        return f"{self.prefix}/slidings/{session_id}"

    def held(self, follower_id: int) -> str:
        """Where the agent process of this follower says that it reads held Slidings (a Batch of a
        neighbour's steps on ``sliding/J``: docs/PROTOCOL.md, "Held Slidings")."""
        return f"{self.prefix}/held/{follower_id}"

    def control(self, follower_id: int) -> str:
        return f"{self.prefix}/control/{follower_id}"

    @property
    def control_all(self) -> str:
        return f"{self.prefix}/control/*"

    def states(self, session_id: str) -> str:
        """The plant's States of one step for the followers of the process whose session is this (a Batch)."""
        return f"{self.prefix}/states/{session_id}"

    def controls(self, session_id: str) -> str:
        """The Controls of one step of the followers of the process whose session is this (a Batch)."""
        return f"{self.prefix}/controls/{session_id}"

    @property
    def controls_all(self) -> str:
        return f"{self.prefix}/controls/*"

    def session_in(self, key: str, kind: str) -> str | None:
        """The Zenoh session id that ``key`` names as a key of ``kind`` ("states", "controls", "slidings"), or None."""
        prefix = f"{self.prefix}/{kind}/"
        tail = key[len(prefix):] if key.startswith(prefix) else ""
        return tail if SESSION_ID_PATTERN.fullmatch(tail) else None

    @property
    def progress(self) -> str:
        return f"{self.prefix}/progress"

    @property
    def stop(self) -> str:
        return f"{self.prefix}/stop"

    @property
    def scenario(self) -> str:
        return f"{self.prefix}/scenario"

    @property
    def live(self) -> str:
        """The plant's queryable: the ids of the followers whose liveliness tokens it sees (JSON)."""
        return f"{self.prefix}/live"

    def checkpoint(self, follower_id: int) -> str:
        return f"{self.prefix}/checkpoint/{follower_id}"

    @property
    def checkpoint_all(self) -> str:
        return f"{self.prefix}/checkpoint/*"

    def fault(self, index: int) -> str:
        return f"{self.prefix}/fault/{index}"

    @property
    def fault_all(self) -> str:
        return f"{self.prefix}/fault/*"

    def report(self, follower_id: int) -> str:
        return f"{self.prefix}/report/{follower_id}"

    @property
    def alive_plant(self) -> str:
        return f"{self.prefix}/alive/plant"

    def alive_agent(self, follower_id: int) -> str:
        return f"{self.prefix}/alive/agent/{follower_id}"

    @property
    def alive_agents(self) -> str:
        return f"{self.prefix}/alive/agent/*"

    @property
    def alive_all(self) -> str:
        return f"{self.prefix}/alive/**"

    def follower_in(self, key: str, kind: str) -> int | None:
        """The follower id that ``key`` names as a key of ``kind`` ("state", "sliding", "control",
        "checkpoint", "report", "alive/agent") of this run, or None if it names none exactly."""
        prefix = self._kinds.get(kind) or f"{self.prefix}/{kind}/"
        return canonical_id(key[len(prefix):]) if key.startswith(prefix) else None


MAX_FOLLOWER_ID = 9999


def canonical_id(text: str) -> int | None:
    """A follower id written exactly as sff writes it (1-9999 in decimal, no sign, no leading zero),
    else None: ``02``, ``+2``, ``２`` and ``*`` name no follower."""
    if not (text.isascii() and text.isdigit() and 0 < len(text) <= 4 and text[0] != "0"):
        return None
    return int(text)


def follower_of(key: str, prefix: str) -> int | None:
    """The follower a key names, if it is exactly ``prefix`` followed by a canonical id (a wildcard,
    another run's prefix or a non-canonical id name none)."""
    return canonical_id(key[len(prefix):]) if key.startswith(prefix) else None

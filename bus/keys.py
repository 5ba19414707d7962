"""Key expressions of one run. Every key of a run lives under ``sff/<run_id>/``."""

from __future__ import annotations

import re
from dataclasses import dataclass

RUN_ID_PATTERN = re.compile(r"^[A-Za-z0-9_-]{1,64}$")


def check_run_id(run_id: str) -> str:
    if not isinstance(run_id, str) or not RUN_ID_PATTERN.fullmatch(run_id):
        raise ValueError(f"run id must be 1-64 characters of A-Z a-z 0-9 _ -, found {run_id!r}")
    return run_id


@dataclass(frozen=True)
class Keys:
    run_id: str

    def __post_init__(self) -> None:
        check_run_id(self.run_id)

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

    def control(self, follower_id: int) -> str:
        return f"{self.prefix}/control/{follower_id}"

    @property
    def control_all(self) -> str:
        return f"{self.prefix}/control/*"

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


def _is_small_int(text: str) -> bool:
    return text.isascii() and text.isdigit() and len(text) < 6


def last_int(key: str) -> int | None:
    """The trailing integer of a key (the follower id of state/control/alive keys)."""
    tail = key.rsplit("/", 1)[-1]
    return int(tail) if _is_small_int(tail) else None

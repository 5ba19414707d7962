"""docs/PROTOCOL.md's table of message kinds is the protocol table (bus/protocol.py), cell by
cell, and every row's key is the one its Keys method makes."""

from __future__ import annotations

import re
from pathlib import Path

from sff.bus.protocol import ROWS, Row, key_of, key_pattern

DOC = Path(__file__).resolve().parents[2] / "docs" / "PROTOCOL.md"
COLUMNS = ("kind", "key", "Keys", "messages", "transport", "senders", "receivers", "max bytes", "timeout s",
           "whose answer counts", "batched", "signed", "keyless")


def cells(r: Row) -> list[str]:
    """A row as the document writes it (the last column, what a foreign agent does, is prose)."""
    roles = lambda rs: ", ".join(sorted(x.value for x in rs))  # noqa: E731
    return [f"`{r.name}`", f"`{r.pattern}`", f"`{r.key}`", ", ".join(m.__name__ for m in r.messages) or "-",
            r.transport.value, roles(r.senders), roles(r.receivers),
            "-" if r.max_bytes is None else str(r.max_bytes),
            "-" if r.query is None else f"{r.query.timeout_s:g}",
            "-" if r.query is None else r.query.answer_counts,
            f"of `{r.batch_of}`" if r.batch_of else "-", "yes" if r.signed else "no", "yes" if r.public else "no"]


def documented() -> tuple[list[str], list[list[str]]]:
    text = DOC.read_text()
    table = text[text.index("| kind | key |"):].split("\n\n")[0].splitlines()
    split = lambda line: [c.strip() for c in line.strip().strip("|").split("|")]  # noqa: E731
    return split(table[0]), [split(line) for line in table[2:]]


def test_the_documents_table_is_the_protocol_table():
    header, rows = documented()
    assert header[:len(COLUMNS)] == list(COLUMNS)
    assert [row[:len(COLUMNS)] for row in rows] == [cells(r) for r in ROWS]


def test_every_query_asks_all_queryables_and_takes_every_answer():
    assert {(r.query.target, r.query.consolidation) for r in ROWS if r.query is not None} == {("all", "none")}
    assert "target ALL" in DOC.read_text() and "consolidation NONE" in DOC.read_text()


def test_each_rows_key_is_the_one_its_keys_method_makes():
    for r in ROWS:
        example = {"follower": 7, "session": "ab12", "fault": "0-start", None: None}[r.variable]
        made = key_pattern(r, "run-1").replace("<I>", "7").replace("<Z>", "ab12").replace("<n>", "0-start")
        assert key_of(r, "run-1", example) == made, r.name
    assert len({r.name for r in ROWS}) == len(ROWS)


def test_every_query_of_sff_is_made_through_the_table():
    """No query is made but by bus.query (which asks as the rows say: every queryable, no
    consolidation): a session.get anywhere else could fall back to Zenoh's default target, which a
    stranger's complete queryable captures."""
    root = DOC.parents[1]
    callers = {str(p.relative_to(root)) for package in ("bus", "plant", "agents", "scenarios")
               for p in (root / package).rglob("*.py") if re.search(r"session\.get\(", p.read_text())}
    assert callers == {"bus/query.py"}

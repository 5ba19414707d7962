"""results.h5 ``/links/``: what each receiver measured per message, one table for all links, written as the run goes.

An agent keeps its links' records (``bus.network.LinkReceiver``) only until the plant has written
them. Every ``plant.link_report_steps`` steps the plant asks each live follower for the rest (a
``ReportRequest`` naming how many receptions and deliveries of each link it holds), takes the
answer's new records and, at most ``every_s`` later (``flush``), appends what all the answers since
brought as one write per series; at the end it asks once more, without a payload, for what remains.
So neither process grows with the length of the run (a bare run, which writes no results.h5, keeps
them in an HDF5 file in memory), and a follower that dies leaves its links' records up to its last
answer.

The layout (netCDF-4 dimension scales, so that ``xarray.open_dataset(path, engine="h5netcdf",
group="links")`` labels it): dimension ``link``, one entry per link in the order of its first
report, with ``from``, ``to``, ``duplicates_discarded`` and ``out_of_order``; dimension
``message``, every reception on any link (its send step, the imposed delay, the transport latency,
its fate) with ``message_link``, the index along ``link`` of the link it came on; dimension
``delivery``, every message delivered to a law, with ``delivery_link``. A link's records are in the
order they were measured (``sff.scenarios.report.rundir.read_links`` splits the table per link);
the links' records interleave report by report. A thousand links' reports are a dozen writes, not
ten thousand groups and datasets (20 s at the end of a 1,000-follower run).

A restarted follower is another process: its records count from 0 again. The plant tells the
processes apart by the session that answered (only the follower's own is taken) and appends the new
process's records after those of the one before, so a link's series is the whole run's.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from sff.bus.messages import LinkReport, MessageRejected
from sff.plant.recorder import require_room

GROUP = "links"
# name: (the report's array it comes from, dtype, unit) of each dimension's series
MESSAGE_SERIES: dict[str, tuple[str, str, str]] = {
    "message_link": ("", "i4", "1"),  # the index along `link` of the link the message came on
    "send_step": ("received_send_step", "i8", "1"),
    "send_time_s": ("received_send_step", "f8", "s"),
    "imposed_delay_s": ("imposed_delay_s", "f8", "s"),
    "transport_latency_s": ("transport_latency_s", "f8", "s"),
    "fate": ("fate", "i1", "0 delivered, 1 lost, 2 delivered and duplicated"),
}
DELIVERY_SERIES: dict[str, tuple[str, str, str]] = {
    "delivery_link": ("", "i4", "1"),
    "delivered_send_step": ("delivered_send_step", "i8", "1"),
    "delivered_step": ("delivered_step", "i8", "1"),
    "measured_delay_s": ("delivered_step", "f8", "s"),
}
LINK_FIELDS = ("from", "to", "duplicates_discarded", "out_of_order")  # per link, dtype i8
SERIES = {"message": MESSAGE_SERIES, "delivery": DELIVERY_SERIES}  # by dimension
INDEX = {"message": "message_link", "delivery": "delivery_link"}
LONG_NAMES = {"link": "directed link, in the order of its first report", "message": "message received on a link",
              "delivery": "message delivered to the law", "message_link": "the link (index along link) it came on",
              "delivery_link": "the link (index along link) it came on"}
NOT_A_VARIABLE = "This is a netCDF dimension but not a netCDF variable."  # (h5netcdf's mark of a bare dimension)
PENDING_ROWS_MAX = 1 << 20  # records taken but not yet written beyond which a take writes them at once


@dataclass
class _Link:
    index: int  # along the file's `link` dimension
    received: int = 0  # records taken (in the file or pending)
    delivered: int = 0
    session: str | None = None  # the process of the receiver whose records come now
    received_base: int = 0  # records taken before that process's first
    delivered_base: int = 0
    counts_before: tuple[int, int] = (0, 0)  # duplicates discarded, out of order: the processes before
    counts: tuple[int, int] = (0, 0)  # the same, of the current process (its running totals)


class LinkSeries:
    """The links' records of a run in an open HDF5 file (results.h5, or one in memory for a run
    without results), taken report by report and appended at each ``flush``."""

    def __init__(self, file: h5py.File, dt_s: float, chunk_rows: int,
                 links: set[tuple[int, int]] | None = None) -> None:
        self.file = file
        self.dt_s = dt_s
        self.chunk_rows = max(16, int(chunk_rows))
        self.allowed = links  # the run's (sender, receiver) pairs; None: any
        self.links: dict[tuple[int, int], _Link] = {}
        self.into: dict[int, list[tuple[int, int]]] = {}  # receiver: its links, in the order of their first report
        self.pending: dict[str, list[list[np.ndarray]]] = {dim: [] for dim in SERIES}  # per dimension: a row of arrays per take
        self.pending_rows = 0
        self.written_rows = {dim: 0 for dim in SERIES}
        self.written_links = 0
        self.counts_changed = False
        self._flushed_at = 0.0

    @classmethod
    def in_memory(cls, dt_s: float, chunk_rows: int, links: set[tuple[int, int]] | None = None) -> LinkSeries:
        """For a run that writes no results.h5 (bare, a benchmark mode): the same series, in an HDF5
        file in memory - the plant then holds the whole run's records, as the agents would."""
        return cls(h5py.File(f"links-{id(object())}.h5", "w", driver="core", backing_store=False), dt_s, chunk_rows,
                   links)

    def held(self, receiver: int, session: str | None) -> tuple[tuple[int, int, int], ...]:
        """What the plant holds of the links into ``receiver`` from its process ``session``, as a
        ReportRequest names it: (sender, receptions, deliveries) of that process's records."""
        if session is None:
            return ()
        links = [(pair[0], self.links[pair]) for pair in sorted(self.into.get(receiver, ()))]
        return tuple((sender, link.received - link.received_base, link.delivered - link.delivered_base)
                     for sender, link in links if link.session == session)

    def take(self, report: LinkReport, session: str) -> int:
        """Take what ``report`` (from the receiver's process ``session``) holds beyond what the plant
        has; returns the number of records taken. A report that starts beyond the plant's records
        (a hole) or disagrees with itself is refused (MessageRejected), and nothing of it is taken."""
        plan, seen = [], set()
        for entry in report.links:
            pair = (entry["sender"], entry["receiver"])
            if pair in seen or (self.allowed is not None and pair not in self.allowed):
                raise MessageRejected("link_report", f"link {pair[0]}-{pair[1]}: " +
                                      ("listed twice" if pair in seen else "not a link of this run"))
            seen.add(pair)
            link = self.links.get(pair)
            same = link is not None and link.session == session
            held_r = link.received - link.received_base if same else 0
            held_d = link.delivered - link.delivered_base if same else 0
            if entry["received_from"] > held_r or entry["delivered_from"] > held_d:
                raise MessageRejected("link_report", f"link {entry['sender']}-{entry['receiver']}: records from "
                                      f"{entry['received_from']}/{entry['delivered_from']}, the plant holds "
                                      f"{held_r}/{held_d}")
            plan.append((pair, entry, held_r - entry["received_from"], held_d - entry["delivered_from"]))
        taken = 0
        for pair, entry, skip_r, skip_d in plan:
            link = self._link(pair)
            if link.session != session:  # the first answer of this receiver's process
                if link.session is not None:
                    link.counts_before = tuple(a + b for a, b in zip(link.counts_before, link.counts))
                    link.counts = (0, 0)
                link.session, link.received_base, link.delivered_base = session, link.received, link.delivered
            taken += self._take_records(link, entry, skip_r, skip_d)
            # running totals of the process: they only rise (a slower answer to an earlier request has less)
            counts = (max(link.counts[0], entry["duplicates_discarded"]), max(link.counts[1], entry["out_of_order"]))
            self.counts_changed |= counts != link.counts
            link.counts = counts
        if self.pending_rows > PENDING_ROWS_MAX:
            self.flush()
        return taken

    @property
    def unwritten(self) -> bool:
        """Whether records or counts were taken since the last flush."""
        return bool(self.pending_rows) or self.counts_changed

    def flush(self, every_s: float = 0.0) -> None:
        """Append what was taken since the last flush (one write per series) and put it on disk;
        with ``every_s``, only if the last flush is that old (a burst of 1,000 reports is then a few
        writes, not one per report and link)."""
        now = time.monotonic()
        if now - self._flushed_at < every_s:
            return
        self._write()
        self.file.flush()
        self._flushed_at = now

    def _link(self, pair: tuple[int, int]) -> _Link:
        if pair not in self.links:
            self.links[pair] = _Link(len(self.links))
            self.into.setdefault(pair[1], []).append(pair)
            self.counts_changed = True
        return self.links[pair]

    def _take_records(self, link: _Link, entry: dict, skip_r: int, skip_d: int) -> int:
        n = {"message": len(entry["fate"]) - skip_r, "delivery": len(entry["delivered_step"]) - skip_d}
        for dim, series in SERIES.items():
            if n[dim] <= 0:
                continue
            skip = skip_r if dim == "message" else skip_d
            row = [np.full(n[dim], link.index, dtype="i4") if not source else np.asarray(entry[source][skip:])
                   for source, _, _ in series.values()]
            self.pending[dim].append(row)
        link.received += max(n["message"], 0)
        link.delivered += max(n["delivery"], 0)
        self.pending_rows += max(n["message"], 0) + max(n["delivery"], 0)
        return max(n["message"], 0) + max(n["delivery"], 0)

    def _write(self) -> None:
        """The pending records appended, dimension by dimension, and the per-link table rewritten
        if a link came or a count changed."""
        if not self.unwritten:
            return
        columns = {dim: [np.concatenate(column) for column in zip(*rows)] if rows else [] for dim, rows in self.pending.items()}
        self._room_for(sum(c.nbytes for cols in columns.values() for c in cols) + 32 * len(self.links))
        g = self._group()
        for dim, cols in columns.items():
            if not cols:
                continue
            values = dict(zip(SERIES[dim], cols))
            if dim == "message":
                values["send_time_s"] = values["send_time_s"] * self.dt_s
            else:
                values["measured_delay_s"] = (values["measured_delay_s"] - values["delivered_send_step"]) * self.dt_s
            start, stop = self.written_rows[dim], self.written_rows[dim] + len(cols[0])
            g[dim].resize(stop, axis=0)  # the bare dimension: its size only, no data
            for name, column in values.items():
                ds = g[name]
                ds.resize(stop, axis=0)
                ds[start:stop] = column
            self.written_rows[dim] = stop
        if self.counts_changed:
            table = np.array([(s, r, *(a + b for a, b in zip(link.counts_before, link.counts)))
                              for (s, r), link in self.links.items()], dtype="i8").reshape(-1, len(LINK_FIELDS))
            g["link"].resize(len(table), axis=0)
            g["link"][self.written_links:] = np.arange(self.written_links, len(table))
            self.written_links = len(table)
            for k, name in enumerate(LINK_FIELDS):
                g[name].resize(len(table), axis=0)
                g[name][:] = table[:, k]
            self.counts_changed = False
        self.pending = {dim: [] for dim in SERIES}
        self.pending_rows = 0

    def _group(self) -> h5py.Group:
        """/links, created with its (empty) datasets the first time."""
        if GROUP in self.file:
            return self.file[GROUP]
        g = self.file.create_group(GROUP)
        link_chunk = max(16, min(len(self.allowed) if self.allowed else 1024, self.chunk_rows))

        def dataset(name: str, dtype: str, chunk: int) -> h5py.Dataset:
            return g.create_dataset(name, shape=(0,), maxshape=(None,), chunks=(chunk,), dtype=dtype, track_times=False)

        scales = {"link": dataset("link", "i8", link_chunk)}
        scales["link"].make_scale("link")
        for dim in SERIES:  # a dimension without values (xarray numbers its entries)
            scales[dim] = dataset(dim, "i1", self.chunk_rows)
            scales[dim].make_scale(f"{NOT_A_VARIABLE}{0:10}")
        for name in LINK_FIELDS:
            dataset(name, "i8", link_chunk).dims[0].attach_scale(scales["link"])
        for name in ("duplicates_discarded", "out_of_order"):
            g[name].attrs["coordinates"] = "from to"
        for dim, series in SERIES.items():
            for name, (_, dtype, unit) in series.items():
                ds = dataset(name, dtype, self.chunk_rows)
                ds.attrs["units"] = unit
                if name != INDEX[dim]:
                    ds.attrs["coordinates"] = INDEX[dim]  # xarray: each series labelled by its link
                ds.dims[0].attach_scale(scales[dim])
        for name, long_name in LONG_NAMES.items():
            g[name].attrs["long_name"] = long_name
        return g

    def _room_for(self, nbytes: int) -> None:
        if self.file.driver != "core":  # a file in memory needs no disk
            require_room(Path(self.file.filename).parent, nbytes, "the links' records need")

    def summaries(self) -> list[dict]:
        """The summary.json entry of every link, in (from, to) order, from the table in the file
        (read once, the statistics of all links of one length at a time; ``flush`` first: what is
        not written is not counted)."""
        if GROUP not in self.file:
            return []
        g = self.file[GROUP]
        n = len(self.links)
        link, fate = g["message_link"][:], g["fate"][:]
        delivered = g["delivery_link"][:]
        counts = {name: g[name][:] for name in ("duplicates_discarded", "out_of_order")}
        kept = fate != 1
        imposed = stats_by_link(g["imposed_delay_s"][:][kept], link[kept], n)
        measured = stats_by_link(g["measured_delay_s"][:], delivered, n)
        latency = stats_by_link(g["transport_latency_s"][:], link, n, ("median", "p99"))
        sent, lost = np.bincount(link, minlength=n), np.bincount(link[fate == 1], minlength=n)
        duplicated, delivered = np.bincount(link[fate == 2], minlength=n), np.bincount(delivered, minlength=n)
        return [{
            "from": sender,
            "to": receiver,
            "sent": int(sent[k]),
            "delivered": int(delivered[k]),
            "lost": int(lost[k]),
            "duplicated": int(duplicated[k]),
            "duplicates_discarded": int(counts["duplicates_discarded"][k]),
            "out_of_order": int(counts["out_of_order"][k]),
            "imposed_delay_s": imposed[k],
            "measured_delay_s": measured[k],
            "transport_latency_s": latency[k],
        } for (sender, receiver), k in sorted((pair, link.index) for pair, link in self.links.items())]


def split_by_link(link_of_row: np.ndarray):
    """For a table's link column: a function giving the rows of link k, in the table's order (one
    stable sort for all links instead of a scan per link)."""
    order = np.argsort(link_of_row, kind="stable")
    bounds = np.searchsorted(link_of_row[order], np.arange(int(link_of_row.max(initial=-1)) + 2))

    def rows(k: int) -> np.ndarray:
        return order[bounds[k]:bounds[k + 1]] if 0 <= k < len(bounds) - 1 else order[:0]

    return rows


QUANTILES = {"min": lambda v: np.min(v, axis=-1), "median": lambda v: np.median(v, axis=-1),
             "p99": lambda v: np.percentile(v, 99, axis=-1), "max": lambda v: np.max(v, axis=-1)}


def stats_by_link(values: np.ndarray, link_of_row: np.ndarray, n_links: int,
                  quantiles: tuple[str, ...] = ("min", "median", "p99", "max")) -> list[dict]:
    """Per link k < n_links, the ``quantiles`` of its rows' values ({q: None} for a link without
    any): the links with as many rows as each other as the rows of one matrix, so that 2,000 links
    are a few numpy calls, not 8,000 (the same numbers as one call per link)."""
    out: list[dict] = [{q: None for q in quantiles} for _ in range(n_links)]
    order = np.argsort(link_of_row, kind="stable")
    grouped = values[order]
    counts = np.bincount(link_of_row, minlength=n_links)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    for size in np.unique(counts[counts > 0]):
        links = np.flatnonzero(counts == size)
        matrix = grouped[starts[links][:, None] + np.arange(size)]
        columns = {q: QUANTILES[q](matrix) for q in quantiles}
        for row, k in enumerate(links):
            out[k] = {q: float(columns[q][row]) for q in quantiles}
    return out

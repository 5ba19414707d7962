"""results.h5 ``/links/<from>-<to>/``: what each receiver measured per message, written as the run goes.

An agent keeps its links' records (``bus.network.LinkReceiver``) only until the plant has written
them. Every ``plant.link_report_steps`` steps the plant asks each live follower for the rest (a
``ReportRequest`` naming how many receptions and deliveries of each link it holds), appends the
answer's new records here and flushes the file; at the end it asks once more, without a payload, for
what remains. So neither process grows with the length of the run (a bare run, which writes no
results.h5, keeps them in an HDF5 file in memory), and a follower that dies leaves its links'
records up to its last answer.

A restarted follower is another process: its records count from 0 again. The plant tells the
processes apart by the session that answered (only the follower's own is taken) and appends the new
process's records after those of the one before, so a link's series is the whole run's.

Per link: the per-message series (dimension ``message``: every reception, with its send step, the
imposed delay, the transport latency and its fate) and the per-delivery series (dimension
``delivery``), netCDF-4 dimension scales so that ``xarray.open_dataset(path, engine="h5netcdf",
group="links/1-2")`` labels them; the attributes ``from``, ``to``, ``duplicates_discarded`` and
``out_of_order``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from sff.bus.messages import LinkReport, MessageRejected
from sff.plant.recorder import require_room

# name: (the report's array it comes from, dtype, unit); the per-delivery ones start with "delivered"/"measured".
SERIES: dict[str, tuple[str, str, str]] = {
    "send_step": ("received_send_step", "i8", "1"),
    "send_time_s": ("received_send_step", "f8", "s"),
    "imposed_delay_s": ("imposed_delay_s", "f8", "s"),
    "transport_latency_s": ("transport_latency_s", "f8", "s"),
    "fate": ("fate", "i1", "0 delivered, 1 lost, 2 delivered and duplicated"),
    "delivered_send_step": ("delivered_send_step", "i8", "1"),
    "delivered_step": ("delivered_step", "i8", "1"),
    "measured_delay_s": ("delivered_step", "f8", "s"),
}
DIMENSIONS = {"message": "message received on the link", "delivery": "message delivered to the law"}


def _dimension(name: str) -> str:
    return "delivery" if name.startswith(("delivered", "measured")) else "message"


@dataclass
class _Link:
    group: h5py.Group
    received: int = 0  # records in the file
    delivered: int = 0
    session: str | None = None  # the process of the receiver whose records come now
    received_base: int = 0  # records in the file before that process's first
    delivered_base: int = 0
    counts_before: tuple[int, int] = (0, 0)  # duplicates discarded, out of order: the processes before
    counts: tuple[int, int] = (0, 0)  # the same, of the current process (its running totals)
    written: tuple[int, int] = (0, 0)  # duplicates discarded and out of order as the group's attributes hold them


class LinkSeries:
    """The links' records of a run in an open HDF5 file (results.h5, or one in memory for a run
    without results), appended report by report."""

    def __init__(self, file: h5py.File, dt_s: float, chunk_rows: int,
                 links: set[tuple[int, int]] | None = None) -> None:
        self.file = file
        self.dt_s = dt_s
        self.chunk_rows = max(16, int(chunk_rows))
        self.allowed = links  # the run's (sender, receiver) pairs; None: any
        self.links: dict[tuple[int, int], _Link] = {}
        self._flushed_at = 0.0

    @classmethod
    def in_memory(cls, dt_s: float, chunk_rows: int, links: set[tuple[int, int]] | None = None) -> LinkSeries:
        """For a run that writes no results.h5 (bare, a benchmark mode): the same series, in an HDF5
        file in memory - the plant then holds the whole run's records, as the agents would."""
        return cls(h5py.File(f"links-{id(object())}.h5", "w", driver="core", backing_store=False), dt_s, chunk_rows,
                   links)

    def held(self, receiver: int, session: str | None) -> tuple[tuple[int, int, int], ...]:
        """What the file holds of the links into ``receiver`` from its process ``session``, as a
        ReportRequest names it: (sender, receptions, deliveries) of that process's records."""
        return tuple((sender, link.received - link.received_base, link.delivered - link.delivered_base)
                     for (sender, to), link in sorted(self.links.items())
                     if to == receiver and link.session == session and session is not None)

    def take(self, report: LinkReport, session: str) -> int:
        """Append what ``report`` (from the receiver's process ``session``) holds beyond what the
        file has; returns the number of records appended. A report that starts beyond the file's
        records (a hole) or disagrees with itself is refused (MessageRejected), and nothing of it
        is written."""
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
            plan.append((entry, held_r - entry["received_from"], held_d - entry["delivered_from"]))
        appended = 0
        for entry, skip_r, skip_d in plan:
            link = self._link(entry["sender"], entry["receiver"])
            if link.session != session:  # the first answer of this receiver's process
                if link.session is not None:
                    link.counts_before = tuple(a + b for a, b in zip(link.counts_before, link.counts))
                    link.counts = (0, 0)
                link.session, link.received_base, link.delivered_base = session, link.received, link.delivered
            appended += self._append(link, entry, skip_r, skip_d)
            # running totals of the process: they only rise (a slower answer to an earlier request has less)
            link.counts = (max(link.counts[0], entry["duplicates_discarded"]), max(link.counts[1], entry["out_of_order"]))
            totals = tuple(a + b for a, b in zip(link.counts_before, link.counts))
            if totals != link.written:  # an attribute write costs as much as a dataset's append
                link.group.attrs["duplicates_discarded"], link.group.attrs["out_of_order"] = totals
                link.written = totals
        return appended

    def flush(self, every_s: float = 0.0) -> None:
        """Put what was taken on disk; with ``every_s``, only if the last flush is that old (a burst
        of 1,000 reports flushed after each spent a quarter of its time there)."""
        now = time.monotonic()
        if now - self._flushed_at >= every_s:
            self.file.flush()
            self._flushed_at = now

    def _link(self, sender: int, receiver: int) -> _Link:
        key = (sender, receiver)
        if key not in self.links:
            g = self.file.require_group("links").require_group(f"{sender}-{receiver}")
            g.attrs["from"], g.attrs["to"] = sender, receiver
            g.attrs["duplicates_discarded"], g.attrs["out_of_order"] = 0, 0
            scales = {}
            for dim, long_name in DIMENSIONS.items():
                scale = g.create_dataset(dim, shape=(0,), maxshape=(None,), chunks=(self.chunk_rows,), dtype="i8",
                                         track_times=False)
                scale.attrs.update(long_name=long_name, units="1")
                scale.make_scale(dim)
                scales[dim] = scale
            for name, (_, dtype, unit) in SERIES.items():
                ds = g.create_dataset(name, shape=(0,), maxshape=(None,), chunks=(self.chunk_rows,), dtype=dtype,
                                      track_times=False)
                ds.attrs["units"] = unit
                ds.dims[0].attach_scale(scales[_dimension(name)])
            self.links[key] = _Link(g)
        return self.links[key]

    def _append(self, link: _Link, entry: dict, skip_r: int, skip_d: int) -> int:
        new = {name: entry[source][skip_d if _dimension(name) == "delivery" else skip_r:]
               for name, (source, _, _) in SERIES.items()}
        new["send_time_s"] = new["send_time_s"] * self.dt_s
        new["measured_delay_s"] = (new["measured_delay_s"] - new["delivered_send_step"]) * self.dt_s
        n = {"message": len(new["send_step"]), "delivery": len(new["delivered_step"])}
        if not n["message"] and not n["delivery"]:
            return 0
        self._room_for(sum(v.nbytes for v in new.values()))
        start = {"message": link.received, "delivery": link.delivered}
        g = link.group  # (open dataset handles, kept per link, held 450 MB at 2,000 links)
        for dim in DIMENSIONS:
            stop = start[dim] + n[dim]
            g[dim].resize(stop, axis=0)
            g[dim][start[dim]:stop] = np.arange(start[dim], stop, dtype="i8")
        for name, values in new.items():
            dim = _dimension(name)
            ds = g[name]
            ds.resize(start[dim] + n[dim], axis=0)
            ds[start[dim]:] = values
        link.received += n["message"]
        link.delivered += n["delivery"]
        return n["message"] + n["delivery"]

    def _room_for(self, nbytes: int) -> None:
        if self.file.driver != "core":  # a file in memory needs no disk
            require_room(Path(self.file.filename).parent, nbytes, "the links' records need")

    def summaries(self) -> list[dict]:
        """The summary.json entry of every link, from its series in the file (read back one link at a
        time)."""
        out = []
        for (sender, receiver), link in sorted(self.links.items()):
            g = link.group
            fate = g["fate"][:]
            out.append({
                "from": sender,
                "to": receiver,
                "sent": int(len(fate)),
                "delivered": int(g["delivered_step"].shape[0]),
                "lost": int(np.sum(fate == 1)),
                "duplicated": int(np.sum(fate == 2)),
                "duplicates_discarded": int(g.attrs["duplicates_discarded"]),
                "out_of_order": int(g.attrs["out_of_order"]),
                "imposed_delay_s": _stats(g["imposed_delay_s"][:][fate != 1]),
                "measured_delay_s": _stats(g["measured_delay_s"][:]),
                "transport_latency_s": _stats(g["transport_latency_s"][:], ("median", "p99")),
            })
        return out


def _stats(values: np.ndarray, quantiles: tuple[str, ...] = ("min", "median", "p99", "max")) -> dict:
    if len(values) == 0:
        return {q: None for q in quantiles}
    table = {"min": np.min, "median": np.median, "p99": lambda v: np.percentile(v, 99), "max": np.max}
    return {q: float(table[q](values)) for q in quantiles}

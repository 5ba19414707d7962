"""Link records leave the agent as the run goes (issue 17, flat memory): an agent's LinkReceiver
forgets what the plant acknowledges, the plant's LinkSeries appends each report's new records to
results.h5's table of all links, and a link's series in the file is the whole run's - the same as
one report at the end would have held - through lost, overlapping and out-of-order answers and a
restarted follower, with other links' records interleaved (issue 27: one table, not a group per link)."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from sff.bus import network as net
from sff.bus.messages import LinkReport, MessageRejected, ReportRequest, decode_report_query
from sff.bus.network import BernoulliLoss, DrawStream, JitterDelay, LinkModel, LinkReceiver
from sff.plant.links import LinkSeries, stats_by_link
from sff.scenarios.report.rundir import read_links

DT = 0.01


def model(seed: int = 3, sender: int = 1, receiver: int = 2) -> LinkModel:
    """A link with random delays, loss and duplicates: every series differs from a plain count."""
    return LinkModel(sender, receiver,
                     delay=JitterDelay("uniform", 0.0, 0.08, DrawStream(seed, sender, receiver, net.DELAY)),
                     loss=BernoulliLoss(0.1, DrawStream(seed, sender, receiver, net.LOSS)),
                     duplicate_p=0.1, reference="send",
                     duplicate_draws=DrawStream(seed, sender, receiver, net.DUPLICATE),
                     reorder_draws=DrawStream(seed, sender, receiver, net.REORDER),
                     duplicate_delay_draws=DrawStream(seed, sender, receiver, net.DUPLICATE_DELAY))


def step(rx: LinkReceiver, k: int) -> None:
    rx.receive(k, k, k * DT, (float(k), 0.0, 0.0), 1e-4 * (k % 7))
    rx.advance_to(k)


def wire(rx: LinkReceiver, receiver: int = 2) -> LinkReport:
    """What the agent answers, through the codec (as the plant reads it)."""
    return LinkReport.decode(LinkReport(receiver, (rx.packed_report(),)).encode())


def acknowledge(rx: LinkReceiver, series: LinkSeries, session: str, receiver: int = 2) -> None:
    """The agent's side of a ReportRequest (agents.process): forget what the plant holds."""
    request = decode_report_query(ReportRequest(0, series.held(receiver, session)).encode())
    for _sender, received, delivered in request.held:
        rx.acknowledge(received, delivered)


def file_series(series: LinkSeries, pair: tuple[int, int] = (1, 2)) -> dict[str, np.ndarray]:
    """One link's series as the file holds them (what was taken written first)."""
    series.flush()
    return read_links(series.file)[pair]


def test_the_series_in_the_file_is_the_whole_runs_and_the_agent_keeps_one_period():
    full, chunked = LinkReceiver(model(), DT), LinkReceiver(model(), DT)
    series = LinkSeries.in_memory(DT, 512)
    held_max = 0
    for k in range(5000):
        step(full, k)
        step(chunked, k)
        if k % 300 == 299:  # the plant's ReportRequest: ack what it holds, take the rest
            acknowledge(chunked, series, "agent-a")
            held_max = max(held_max, len(chunked.received_fate))
            series.take(wire(chunked), "agent-a")
    acknowledge(chunked, series, "agent-a")
    series.take(wire(chunked), "agent-a")  # the query at the end (its reply overlaps nothing new)
    assert held_max <= 2 * 300  # at most the period since the last acknowledgement, and the one before
    whole = full.report()
    got = file_series(series)
    assert np.array_equal(got["send_step"], whole["received_send_step"])
    assert np.array_equal(got["fate"], whole["fate"]) and 0 < np.sum(whole["fate"] == 1) < 1000
    assert np.array_equal(got["imposed_delay_s"], whole["imposed_delay_s"])
    assert np.array_equal(got["transport_latency_s"], whole["transport_latency_s"])
    assert np.array_equal(got["delivered_step"], whole["delivered_step"])
    assert np.array_equal(got["delivered_send_step"], whole["delivered_send_step"])
    assert np.allclose(got["measured_delay_s"], (whole["delivered_step"] - whole["delivered_send_step"]) * DT)
    assert len(got["send_time_s"]) == 5000 and len(got["measured_delay_s"]) == len(whole["delivered_step"])
    (summary,) = series.summaries()
    assert summary["sent"] == 5000 and summary["lost"] == int(np.sum(whole["fate"] == 1))
    assert summary["duplicated"] == int(np.sum(whole["fate"] == 2)) > 0
    assert summary["duplicates_discarded"] == whole["duplicates_discarded"] > 0
    assert summary["imposed_delay_s"]["max"] == pytest.approx(float(np.max(whole["imposed_delay_s"][whole["fate"] != 1])))
    assert summary["measured_delay_s"]["median"] == pytest.approx(
        float(np.median((whole["delivered_step"] - whole["delivered_send_step"]) * DT)))


def test_answers_that_overlap_or_come_out_of_order_append_nothing_twice():
    rx = LinkReceiver(model(), DT)
    series = LinkSeries.in_memory(DT, 64)
    for k in range(100):
        step(rx, k)
    early = wire(rx)
    for k in range(100, 200):
        step(rx, k)
    late = wire(rx)
    assert series.take(late, "a") > 0
    assert series.take(early, "a") == 0  # the slower answer to an earlier request: all held already
    assert series.take(late, "a") == 0  # the same answer twice
    assert np.array_equal(file_series(series)["send_step"], np.arange(200))


def test_a_report_beyond_what_the_plant_holds_is_refused_and_nothing_is_written():
    rx = LinkReceiver(model(), DT)
    series = LinkSeries.in_memory(DT, 64)
    for k in range(100):
        step(rx, k)
    rx.acknowledge(50, 40)  # an agent that forgot records the plant never had
    with pytest.raises(MessageRejected, match="records from 50/40, the plant holds 0/0"):
        series.take(wire(rx), "a")
    series.flush()
    assert "links" not in series.file


def test_a_restarted_follower_s_records_follow_those_of_the_process_before():
    series = LinkSeries.in_memory(DT, 64)
    first = LinkReceiver(model(), DT)
    for k in range(300):
        step(first, k)
        if k == 199:
            series.take(wire(first), "first")
            first_duplicates = first.duplicates_discarded  # its count at its last answer
    # killed at step 300: its records after the answer at step 199 are lost with it
    second = LinkReceiver(model(), DT)
    assert series.held(2, "second") == ()  # a new process: nothing of its own is held
    for k in range(500, 800):
        step(second, k)
        if k == 649:
            series.take(wire(second), "second")
            acknowledge(second, series, "second")
            assert series.held(2, "second")[0][1] == len(range(500, 650))
    series.take(wire(second), "second")
    send = file_series(series)["send_step"]
    assert np.array_equal(send, np.r_[np.arange(200), np.arange(500, 800)])
    (summary,) = series.summaries()
    expected = first_duplicates + second.duplicates_discarded
    assert summary["sent"] == 500 and summary["duplicates_discarded"] == expected


def test_the_table_is_written_to_results_h5_with_its_dimensions_and_read_by_xarray(tmp_path):
    import sff

    path = tmp_path / "results.h5"
    receivers = {pair: LinkReceiver(model(sender=pair[0], receiver=pair[1]), DT) for pair in ((1, 2), (3, 2), (2, 3))}
    with h5py.File(path, "w") as f:
        f["t"] = np.arange(150) * DT  # (what makes it a run's results for open_run)
        f["t"].make_scale("t")
        series = LinkSeries(f, DT, 64)
        for k in range(150):
            for rx in receivers.values():
                step(rx, k)
        series.take(LinkReport.decode(LinkReport(2, (receivers[(3, 2)].packed_report(),
                                                     receivers[(1, 2)].packed_report())).encode()), "a")
        series.take(wire(receivers[(2, 3)], receiver=3), "b")
        series.flush()
    with h5py.File(path) as f:
        g = f["links"]
        assert len(g) == 3 + 4 + 6 + 4  # dimensions, per link, per message, per delivery: whatever the number of links
        assert (list(g["from"][:]), list(g["to"][:])) == ([3, 1, 2], [2, 2, 3])  # in the order of the first report
        assert g["fate"].dims[0][0].name == "/links/message" and g["from"].dims[0][0].name == "/links/link"
        assert g["delivered_step"].dims[0][0].name == "/links/delivery"
        assert g["send_time_s"].attrs["units"] == "s" and g["send_time_s"][-1] == pytest.approx(149 * DT)
    run = sff.open_run(tmp_path)
    links = run.links
    assert dict(links.sizes) == {"link": 3, "message": 450, "delivery": len(links.delivered_step)}
    assert links.send_step.coords["message_link"].shape == (450,) and list(links["from"].values) == [3, 1, 2]
    one = run.link(1, 2)
    whole = receivers[(1, 2)].report()
    assert np.array_equal(one.send_step.values, whole["received_send_step"])
    assert np.array_equal(one.delivered_step.values, whole["delivered_step"])
    assert one.attrs["duplicates_discarded"] == whole["duplicates_discarded"] and one.attrs["from"] == 1
    with pytest.raises(sff.RunDataError, match="no link 2 -> 1 recorded; links: 1-2, 2-3, 3-2"):
        run.link(2, 1)
    run.close()


def test_interleaved_links_and_a_restarted_follower_keep_each_links_series_and_counts():
    """Several receivers answer in turn, one of them restarted: the table interleaves their
    records, and each link's - read back, and in the summary - is its own, the new process's
    after the old one's; nothing is written before the flush."""
    pairs = [(1, 2), (3, 2), (2, 3), (1, 3)]
    series = LinkSeries.in_memory(DT, 64, links=set(pairs))

    def receivers(seed: int, among) -> dict:  # each with a twin that forgets nothing: the whole series
        return {pair: (LinkReceiver(model(seed, *pair), DT), LinkReceiver(model(seed, *pair), DT)) for pair in among}

    def run(rxs: dict, steps: range, sessions: dict) -> None:
        for k in steps:
            for rx, twin in rxs.values():
                step(rx, k)
                step(twin, k)
            if k % 50 == 49:
                for receiver, session in sessions.items():
                    mine = {pair[0]: rx for pair, (rx, _) in rxs.items() if pair[1] == receiver}
                    series.take(LinkReport.decode(LinkReport(receiver, tuple(rx.packed_report() for rx in mine.values()))
                                                  .encode()), session)
                    for sender, received, delivered in series.held(receiver, session):
                        mine[sender].acknowledge(received, delivered)

    first = receivers(3, pairs)
    run(first, range(200), {2: "2a", 3: "3a"})
    assert "links" not in series.file  # taken, not yet written
    series.flush()
    restarted = receivers(5, pairs[:2]) | {pair: first[pair] for pair in pairs[2:]}  # follower 2 as another process
    run(restarted, range(300, 400), {2: "2b", 3: "3a"})
    series.flush()
    links = read_links(series.file)
    assert list(links) == sorted(pairs)
    assert len(np.unique(series.file["links/message_link"][:200])) == 4  # the links' records interleave
    summaries = {(e["from"], e["to"]): e for e in series.summaries()}
    for pair in pairs:
        parts = [first[pair][1].report()] + ([restarted[pair][1].report()] if pair in pairs[:2] else [])
        whole = {key: np.concatenate([p[key] for p in parts]) for key in ("received_send_step", "fate", "delivered_step")}
        assert np.array_equal(links[pair]["send_step"], whole["received_send_step"])
        assert np.array_equal(links[pair]["fate"], whole["fate"])
        assert np.array_equal(links[pair]["delivered_step"], whole["delivered_step"])
        duplicates = sum(p["duplicates_discarded"] for p in parts)
        assert summaries[pair]["duplicates_discarded"] == links[pair]["duplicates_discarded"] == duplicates
        assert summaries[pair]["sent"] == len(whole["fate"]) and summaries[pair]["lost"] == int(np.sum(whole["fate"] == 1))
        assert summaries[pair]["delivered"] == len(whole["delivered_step"])
    assert np.array_equal(links[(1, 2)]["send_step"], np.r_[np.arange(200), np.arange(300, 400)])


def test_report_requests_round_trip_and_bad_ones_are_refused():
    request = ReportRequest(4000, ((1, 3998, 3990), (3, 4000, 3999)))
    assert decode_report_query(request.encode()) == request
    assert decode_report_query(b"") is None
    for bad in (ReportRequest(1, ((0, 1, 1),)).encode(), b"\x93\x0a\x01\xc0", b"\x93\x0a\x01\x91\x92\x01\x02"):
        with pytest.raises(MessageRejected, match="report_request"):
            decode_report_query(bad)


def test_a_link_listed_twice_or_not_of_the_run_is_refused_and_counts_only_rise():
    series = LinkSeries.in_memory(DT, 64, links={(1, 2), (3, 2)})
    rx = LinkReceiver(model(), DT)
    for k in range(100):
        step(rx, k)
    twice = LinkReport.decode(LinkReport(2, (rx.packed_report(), rx.packed_report())).encode())
    with pytest.raises(MessageRejected, match="1-2: listed twice"):
        series.take(twice, "a")
    stranger = LinkReceiver(model(sender=4), DT)
    step(stranger, 0)
    with pytest.raises(MessageRejected, match="4-2: not a link of this run"):
        series.take(wire(stranger), "a")
    series.flush()
    assert "links" not in series.file  # nothing of either was written
    early = wire(rx)
    for k in range(100, 400):
        step(rx, k)
    late = wire(rx)
    series.take(late, "a")
    series.take(early, "a")  # the slower answer to an earlier request: its running totals are lower
    series.flush()
    (summary,) = series.summaries()
    assert summary["duplicates_discarded"] == rx.duplicates_discarded > early.links[0]["duplicates_discarded"]


def test_the_statistics_of_all_links_at_once_are_those_of_one_link_at_a_time():
    rng = np.random.default_rng(1)
    link = rng.integers(0, 50, size=20000).astype("i4")
    link[link == 7] = 8  # a link without records
    values = rng.standard_normal(20000) * 1e-3
    got = stats_by_link(values, link, 51)
    for k in range(51):
        mine = values[link == k]
        expected = {"min": np.min, "median": np.median, "p99": lambda v: np.percentile(v, 99), "max": np.max}
        assert got[k] == ({q: float(f(mine)) for q, f in expected.items()} if len(mine) else dict.fromkeys(expected))

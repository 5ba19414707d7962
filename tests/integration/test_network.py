"""The network-emulation layer in real runs: imposed against measured delays, loss, partitions."""

from __future__ import annotations

import csv
import json
import re

import numpy as np
import pytest

from sff.plant.results import digest_of, read_datasets
from sff.scenarios.launch.reference import simulate
from sff.scenarios.report.rundir import read_links
from sff.scenarios.spec.loader import load_scenario
from tests.helpers import sff

DT = 0.01


@pytest.fixture(scope="module", params=["receive", "send"])
def mixed_run(tmp_path_factory, request):
    """One 6 s run of the paper's formation with a different model on every directed link, under
    each delay convention."""
    root = tmp_path_factory.mktemp(f"network-{request.param}")
    trace = root / "trace.csv"
    trace.write_text("time_s,delay_s\n0,0.02\n2,0.30\n4,0.05\n6,0.12\n")
    scenario = root / "mixed.toml"
    base = load_scenario("paper")
    import tomli_w

    data = base.model_dump(mode="json", exclude_none=True, by_alias=True)
    data["name"] = "mixed"
    data["sim"]["duration_s"] = 6.0
    data["network"] = {
        "link": [
            {"from": 1, "to": 2, "delay": {"kind": "constant", "value_s": 0.137}, "loss": {"kind": "bernoulli", "p": 0.3}},
            {"from": 2, "to": 1, "delay": {"kind": "sinusoid", "c_s": 0.5, "amplitude_s": -0.3, "omega_rad_s": 2.0},
             "duplicate_p": 0.5},
            {"from": 1, "to": 3, "delay": {"kind": "uniform", "low_s": 0.0, "high_s": 0.2}, "reorder_p": 0.2},
            {"from": 3, "to": 1, "delay": {"kind": "normal", "mean_s": 0.05, "std_s": 0.05},
             "loss": {"kind": "gilbert_elliott", "p_good_to_bad": 0.05, "p_bad_to_good": 0.3}},
            {"from": 2, "to": 3, "delay": {"kind": "lognormal", "mu": -3.0, "sigma": 0.5}},
            {"from": 3, "to": 2, "delay": {"kind": "trace", "file": "trace.csv", "at_end": "hold"}},
        ],
        "partition": [{"start_s": 2.0, "end_s": 3.0, "links": [[2, 3]]}],
        "delay_reference": request.param,
    }
    scenario.write_text(tomli_w.dumps(data))
    out = root / "run"
    result = sff("run", str(scenario), "--out", str(out), "--quiet", "--no-figures")
    assert result.returncode == 0, result.stderr
    return {"scenario": scenario, "out": out, "links": read_links(out / "results.h5"), "reference": request.param,
            "summary": json.loads((out / "summary.json").read_text())}


def test_imposed_equals_measured_to_the_step_for_every_delay_model(mixed_run):
    for (j, i), link in mixed_run["links"].items():
        delivered = link["delivered_send_step"]
        assert len(delivered) > 100, (j, i)
        imposed_by_step = dict(zip(link["send_step"].tolist(), link["imposed_delay_s"].tolist()))
        imposed = np.array([imposed_by_step[k] for k in delivered])
        lag = link["measured_delay_s"] - imposed
        assert np.all(lag >= -1e-9), ((j, i), lag.min())
        if mixed_run["reference"] == "send" or (j, i) == (1, 2):  # "receive": T at the delivery step; exact for a constant
            assert np.all(lag < DT + 1e-9), ((j, i), lag.max())
        assert np.all(link["transport_latency_s"] > 0) and np.median(link["transport_latency_s"]) < 0.05


def test_the_distributed_run_equals_the_in_process_emulation(mixed_run):
    scenario = load_scenario(mixed_run["scenario"])
    receivers: list = []
    reference = simulate(scenario, links_out=receivers)
    assert mixed_run["summary"]["digest"] == digest_of(reference)
    for receiver in receivers:
        expected = receiver.report()
        got = mixed_run["links"][(receiver.model.sender, receiver.model.receiver)]
        np.testing.assert_array_equal(got["imposed_delay_s"], expected["imposed_delay_s"])
        np.testing.assert_array_equal(got["fate"], expected["fate"])
        np.testing.assert_array_equal(got["delivered_step"], expected["delivered_step"])


def test_trace_replay_reproduces_the_trace(mixed_run):
    link = mixed_run["links"][(3, 2)]
    if mixed_run["reference"] == "send":  # the trace's time is the send time
        t, imposed = link["send_time_s"], link["imposed_delay_s"]
    else:  # the receiver's time: the delay in force when each message was taken
        by_step = dict(zip(link["send_step"].tolist(), link["imposed_delay_s"].tolist()))
        t = link["delivered_step"] * DT
        imposed = np.array([by_step[k] for k in link["delivered_send_step"]])
    assert len(t) > 100
    np.testing.assert_allclose(imposed, np.interp(t, [0, 2, 4, 6], [0.02, 0.30, 0.05, 0.12]), atol=1e-12)


def test_observed_loss_rates_match_the_models(mixed_run):
    bernoulli = mixed_run["links"][(1, 2)]
    n = len(bernoulli["fate"])
    lost = np.mean(bernoulli["fate"] == 1)
    assert abs(lost - 0.3) < 5 * np.sqrt(0.3 * 0.7 / n), lost
    ge = mixed_run["links"][(3, 1)]
    expected = 0.05 / (0.05 + 0.3)  # loss_bad = 1 in the bad state, 0 in the good one
    assert abs(np.mean(ge["fate"] == 1) - expected) < 0.08
    for entry in mixed_run["summary"]["links"]:
        link = mixed_run["links"][(entry["from"], entry["to"])]
        assert entry["sent"] == len(link["fate"]) == 600
        assert entry["lost"] == int(np.sum(link["fate"] == 1))
        assert entry["delivered"] == len(link["delivered_step"])


def test_partition_delivers_nothing_inside_the_window_and_resumes_after(mixed_run):
    link = mixed_run["links"][(2, 3)]
    delivered_t = link["delivered_step"] * DT
    sent_t = link["delivered_send_step"] * DT
    assert not np.any((delivered_t >= 2.0) & (delivered_t < 3.0))
    assert not np.any((sent_t >= 2.0) & (sent_t < 3.0))
    assert np.any(delivered_t >= 3.0) and np.any(delivered_t < 2.0)
    other = mixed_run["links"][(3, 2)]
    assert np.any((other["delivered_step"] * DT >= 2.0) & (other["delivered_step"] * DT < 3.0))


def test_duplicates_and_reordering_never_change_the_value_in_use(mixed_run):
    duplicated = mixed_run["links"][(2, 1)]
    assert np.sum(duplicated["fate"] == 2) > 100
    assert len(np.unique(duplicated["delivered_send_step"])) == len(duplicated["delivered_send_step"])
    summary = {(e["from"], e["to"]): e for e in mixed_run["summary"]["links"]}
    assert summary[(2, 1)]["duplicates_discarded"] > 0
    # The same run without the duplicates gives exactly the same trajectories.
    without = simulate(load_scenario(mixed_run["scenario"], ["network.link.1.duplicate_p=0.0"]))
    recorded = read_datasets(mixed_run["out"] / "results.h5")
    for name in ("q", "v", "u", "s"):
        np.testing.assert_array_equal(recorded[name], without[name])
    assert summary[(1, 3)]["out_of_order"] > 0


def test_no_delay_layer_gives_the_plain_digest(tmp_path):
    plain = sff("run", "--out", str(tmp_path / "plain"), "--set", "sim.duration_s=2", "--quiet", "--no-figures")
    zero = sff("run", "--out", str(tmp_path / "zero"), "--set", "sim.duration_s=2", "--quiet", "--no-figures",
               "--set", 'network.default.delay={kind="constant",value_s=0.0}',
               "--set", 'network.default.loss={kind="bernoulli",p=0.0}')
    assert plain.returncode == 0 and zero.returncode == 0, plain.stderr + zero.stderr
    digests = [json.loads((tmp_path / d / "summary.json").read_text())["digest"] for d in ("plain", "zero")]
    assert digests[0] == digests[1]


def test_the_two_phase_step_gives_the_three_phase_digest(tmp_path):
    """paper-delay's links delay every s_j by 0.7 s or more: its step is two-phase (docs/PROTOCOL.md),
    with the trajectories - and the link records - of the three-phase exchange forced by sim.phases."""
    runs = {}
    for phases in ("auto", "three"):
        out = tmp_path / phases
        result = sff("run", "paper-delay", "--out", str(out), "--set", "sim.duration_s=3", "--set",
                     f"sim.phases={phases}", "--quiet", "--no-figures")
        assert result.returncode == 0, result.stderr
        runs[phases] = {"summary": json.loads((out / "summary.json").read_text()), "links": read_links(out / "results.h5")}
    two, three = runs["auto"]["summary"], runs["three"]["summary"]
    assert (two["phases"], three["phases"]) == (2, 3), (two["phases_reason"], three["phases_reason"])
    assert "at least 0.7 s" in two["phases_reason"] and three["phases_reason"] == 'sim.phases = "three"'
    # two phases: the s_j wait for the next State, so their latency runs to when they were taken
    assert (two["transport_latency_to"], three["transport_latency_to"]) == ("taken", "arrival")
    # every link delays by 70 periods or more: each agent held its s_i and put ten steps' in one Batch
    assert (two["sliding_hold_steps"], three["sliding_hold_steps"]) == (10, 1)
    for fid in (1, 2, 3):
        held = re.search(r"(\d+) s_i went in (\d+) held Batches", (tmp_path / "auto" / "logs" / f"agent-{fid}.log").read_text())
        assert held is not None and int(held[1]) >= 290 and 29 <= int(held[2]) <= 30, held
    assert two["digest"] == three["digest"] == digest_of(simulate(load_scenario("paper-delay", ["sim.duration_s=3"])))
    assert two["rejected_by_kind"] == {} and all(f["messages_rejected"] == 0 for f in two["followers"])
    for link, series in runs["auto"]["links"].items():  # every message through its link's emulation, as in three
        for name in ("send_step", "imposed_delay_s", "fate", "delivered_send_step", "delivered_step"):
            np.testing.assert_array_equal(series[name], runs["three"]["links"][link][name], err_msg=f"{link} {name}")
        assert len(series["fate"]) == 300


def test_paper_delay_run_with_law_43_settles_within_15_s(tmp_path):
    out = tmp_path / "paper-delay"  # 20 s of the preset's 60: every follower settles by 10.6 s
    result = sff("run", "paper-delay", "--out", str(out), "--quiet", "--set", "sim.duration_s=20")
    assert result.returncode == 0, result.stderr
    summary = json.loads((out / "summary.json").read_text())
    (warning,) = summary["warnings"]  # Theorem 3's conditions hold; only nu = p/q as printed is flagged
    assert warning.startswith("nu = 1.111")
    for follower in summary["followers"]:
        assert follower["final_position_error_m"] < 0.05
        assert follower["settle_time_s"] is not None and follower["settle_time_s"] < 15.0
        assert follower["max_thrust_n"] <= 2.0
    for entry in summary["links"]:
        assert 0.7 - 1e-9 <= entry["measured_delay_s"]["min"] and entry["measured_delay_s"]["max"] <= 1.7 + DT
    assert (out / "figures" / "network_delays.png").exists() and (out / "figures" / "transport_latency.png").exists()


def test_sweep_writes_a_table_and_heat_maps(tmp_path):
    out = tmp_path / "sweep"
    result = sff("sweep", "paper-delay", "--grid", "network.delay_scale=0,1",
                 "--grid", "controller.law=nftsm-cnn,nftsm-cnn-delay", "--set", "sim.duration_s=1", "--out", str(out),
                 "--quiet", "--no-figures", timeout=600)
    assert result.returncode == 0, result.stderr
    rows = list(csv.DictReader((out / "sweep.csv").open()))
    assert len(rows) == 4
    assert {(r["network.delay_scale"], r["controller.law"]) for r in rows} == {
        ("0", "nftsm-cnn"), ("0", "nftsm-cnn-delay"), ("1", "nftsm-cnn"), ("1", "nftsm-cnn-delay")}
    assert all(r["status"] == "completed" for r in rows)
    assert (out / "sweep_final_position_error_m.png").stat().st_size > 5000  # the sweep's own, all the same
    assert not list(out.glob("run-*/figures"))  # --no-figures: none of each run's
    # runs side by side (as many jobs as cores) are not pinned: their plants would share the first CPU
    tables = [json.loads(path.read_text()) for path in out.glob("run-*/processes.json")]
    assert len(tables) == 4 and all(t["cpus"] == {} for t in tables), tables
    bad = sff("sweep", "paper-delay", "--grid", "network.delay_scale=-1", "--out", str(tmp_path / "bad"))
    assert bad.returncode == 2 and "delay_scale" in bad.stderr

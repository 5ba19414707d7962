"""Unit tests for scenarios.report.figures on small synthetic results.h5 files."""

import hashlib
import json

import h5py
import numpy as np
import pytest

from sff.scenarios.report.figures import make_figures

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
EXPECTED_NAMES = [
    "position_error.png",
    "velocity_error.png",
    "thrust.png",
    "formation_3d.png",
    "sliding.png",
]
FOLLOWER_IDS = np.array([1, 2, 3])
THRUST_LIMIT_N = 0.5


def write_results(run_dir, n_steps=200, optional=True, limit_mode="per_axis"):
    """Synthetic run: followers on circles, errors decaying exponentially."""
    n_followers = len(FOLLOWER_IDS)
    time_s = np.arange(n_steps) * 10.0
    phase = 2 * np.pi * time_s / 1000.0
    offsets = 2 * np.pi * np.arange(n_followers) / n_followers
    angle = phase[:, None] + offsets[None, :]
    q_des = np.stack([100 * np.cos(angle), 50 * np.sin(angle), 30 * np.sin(angle)], axis=2)
    v_des = np.gradient(q_des, time_s, axis=0) if n_steps > 1 else np.zeros_like(q_des)
    time_constant_s = np.array([300.0, 400.0, 500.0])
    decay = np.exp(-time_s[:, None] / time_constant_s[None, :])[:, :, None]
    direction = np.array([[1.0, -0.5, 0.3], [-0.4, 1.0, 0.2], [0.3, 0.6, -1.0]])
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    q = q_des + 20.0 * decay * direction
    v = v_des - 0.05 * decay * direction
    u = -0.9 * THRUST_LIMIT_N * decay * direction  # |u| stays within the limit
    s = (q - q_des) + 100.0 * (v - v_des)

    with h5py.File(run_dir / "results.h5", "w") as h5:
        for name, value in {"t": time_s, "q": q, "v": v, "q_des": q_des,
                            "v_des": v_des, "u": u, "s": s}.items():
            h5.create_dataset(name, data=value)
        if optional:
            weights_norm = 1.0 - decay[:, :, 0]
            nn_active = (time_s[:, None] > 500 + 200 * np.arange(n_followers)).astype(np.int8)
            h5.create_dataset("weights_norm", data=weights_norm)
            h5.create_dataset("nn_active", data=nn_active)
        h5.create_dataset("unrelated", data=np.arange(5))
        h5.attrs["follower_ids"] = FOLLOWER_IDS
        h5.attrs["thrust_limit_n"] = THRUST_LIMIT_N
        h5.attrs["thrust_limit_mode"] = limit_mode
        h5.attrs["tolerance_m"] = 0.1
        h5.attrs["scenario"] = "synthetic"
    return run_dir / "results.h5"


def assert_valid_pngs(run_dir, paths, min_bytes=5_000):
    assert [p.name for p in paths] == EXPECTED_NAMES
    for path in paths:
        assert path.parent == run_dir / "figures"
        assert path.is_file()
        content = path.read_bytes()
        assert content[:8] == PNG_SIGNATURE
        assert len(content) > min_bytes


def drawn(run_dir) -> dict:
    """figures.json: what each figure shows (titles, axes, series)."""
    import json

    return json.loads((run_dir / "figures" / "figures.json").read_text())


def test_the_figures_show_what_they_say(tmp_path):
    write_results(tmp_path)
    make_figures(tmp_path)
    figures = drawn(tmp_path)
    followers = [f"follower {i}" for i in FOLLOWER_IDS]
    position = figures["position_error.png"]
    assert position["title"] == "synthetic: position error e1 = q - q_des"
    norm_axes = position["axes"][0]
    assert norm_axes["ylabel"] == "|e1| [m]" and norm_axes["yscale"] == "log" and norm_axes["xlabel"] == "time [s]"
    assert norm_axes["series"] == [*followers, "tolerance 0.1 m"]  # one curve per follower and the tolerance
    assert [a["title"] for a in position["axes"][1:4]] == ["e1_x", "e1_y", "e1_z"]
    assert all(a["lines"] >= len(FOLLOWER_IDS) for a in position["axes"][1:4])  # every follower on every axis
    assert figures["velocity_error.png"]["axes"][0]["series"] == followers
    thrust = figures["thrust.png"]
    assert len(thrust["axes"]) == len(FOLLOWER_IDS)  # one panel per follower
    assert all(a["series"] == ["u_x", "u_y", "u_z", "limit ±0.5 N (per_axis)"] for a in thrust["axes"])
    sliding = figures["sliding.png"]
    assert sliding["axes"][0]["series"] == followers and sliding["axes"][0]["yscale"] == "log"
    assert [a["ylabel"] for a in sliding["axes"][1:]] == ["NN weights $\\|W\\|_F$", "NN active"]
    assert figures["formation_3d.png"]["axes"][0]["lines"] >= len(FOLLOWER_IDS)


def digest(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.mark.parametrize("limit_mode", ["per_axis", "norm"])
def test_full_run_writes_five_pngs(tmp_path, limit_mode):
    results = write_results(tmp_path, limit_mode=limit_mode)
    before = digest(results)
    paths = make_figures(tmp_path)
    assert_valid_pngs(tmp_path, paths)
    assert digest(results) == before  # opened read-only


def test_accepts_str_path_and_reruns(tmp_path):
    write_results(tmp_path)
    first = make_figures(str(tmp_path))
    second = make_figures(str(tmp_path))
    assert first == second
    assert_valid_pngs(tmp_path, second)


def test_empty_run_still_writes_placeholder_figures(tmp_path):
    write_results(tmp_path, n_steps=0)
    paths = make_figures(tmp_path)
    assert_valid_pngs(tmp_path, paths)


def test_single_step_run(tmp_path):
    write_results(tmp_path, n_steps=1)
    paths = make_figures(tmp_path)
    assert_valid_pngs(tmp_path, paths)


def test_without_optional_datasets(tmp_path):
    write_results(tmp_path, optional=False)
    paths = make_figures(tmp_path)
    assert_valid_pngs(tmp_path, paths)


def test_missing_results_file_raises(tmp_path):
    with pytest.raises(FileNotFoundError):
        make_figures(tmp_path)


def test_network_figure_when_the_file_holds_f_true_and_f_hat(tmp_path):
    results = write_results(tmp_path)
    with h5py.File(results, "a") as h5:
        f_true = np.full(h5["q"].shape, 1e-3)
        h5.create_dataset("f_true", data=f_true)
        h5.create_dataset("f_hat", data=0.5 * f_true)
    paths = make_figures(tmp_path)
    assert [p.name for p in paths] == EXPECTED_NAMES + ["network.png"]
    assert paths[-1].read_bytes()[:8] == PNG_SIGNATURE and paths[-1].stat().st_size > 5_000


def test_compare_draws_the_papers_figures_2_to_4_with_one_column_per_run(tmp_path):
    from sff.scenarios.report.figures import compare_runs

    runs = []
    for name in ("a", "b"):
        (tmp_path / name).mkdir()
        write_results(tmp_path / name)
        runs.append(tmp_path / name)
    paths = compare_runs(runs, tmp_path / "out" / "compare.png")
    assert [p.name for p in paths] == ["compare.png", "compare_position.png", "compare_velocity.png",
                                       "compare_thrust.png", "compare_sliding.png"]
    for path in paths:
        assert path.read_bytes()[:8] == PNG_SIGNATURE and path.stat().st_size > 5_000


def test_a_large_swarm_gets_overlaid_panels_not_one_per_follower_or_link(tmp_path):
    """A 100-follower ring drew 100 thrust panels and 200 link panels (35 s, 380 inches tall);
    beyond MAX_PANELS the followers and links share panels."""
    from sff.scenarios.report.figures import MAX_PANELS, plot_link_delays, plot_thrust, plot_transport_latency

    n, steps = MAX_PANELS + 28, 50
    time_s = np.arange(steps) * 0.01
    data = {"t": time_s, "u": np.random.default_rng(1).normal(size=(steps, n, 3)), "follower_ids": list(range(1, n + 1)),
            "thrust_limit_n": 2.0, "thrust_limit_mode": "per_axis", "scenario": "big"}
    plot_thrust(data, tmp_path / "thrust.png")
    links = [{"name": f"{i}->{i % n + 1}", "send_time_s": time_s, "imposed_delay_s": np.full(steps, 0.1),
              "fate": np.where(np.arange(steps) == i % steps, 1, 0), "delivered_send_step": np.arange(steps),
              "measured_delay_s": np.full(steps, 0.1)} for i in range(1, 2 * n + 1)]
    plot_link_delays(links, 0.01, "big", tmp_path / "network_delays.png")
    figures = json.loads((tmp_path / "figures.json").read_text())
    thrust = figures["thrust.png"]
    assert thrust["title"] == f"big: applied thrust, all {n} followers"
    assert [a["ylabel"] for a in thrust["axes"]] == ["u_x [N]", "u_y [N]", "u_z [N]"]
    # the followers' spread (bands, their median), not a line each: n lines were a smear of colours
    assert all(a["lines"] == 3 and a["series"] == ["median", "limit ±2 N (per_axis)"] for a in thrust["axes"])
    (delays,) = figures["network_delays.png"]["axes"]
    assert delays["title"] == f"all {2 * n} links" and delays["lines"] == 3  # one of each for all links, not 3 a link
    assert delays["series"] == ["imposed T_ij(t)", "measured at the receiver", "lost"]  # each once
    assert (tmp_path / "network_delays.png").stat().st_size < 2_000_000
    plot_transport_latency([link | {"transport_latency_s": np.full(steps, 1e-4)} for link in links], "big",
                           tmp_path / "transport_latency.png")
    (latency,) = json.loads((tmp_path / "figures.json").read_text())["transport_latency.png"]["axes"]
    assert latency["legend"] == [f"all {2 * n} links"]  # one histogram of all, not 80


def test_the_effort_figure_shows_each_followers_delta_v(tmp_path):
    path = write_results(tmp_path)
    with h5py.File(path, "a") as h5:
        h5.attrs["dt_s"] = 10.0
        h5.attrs["true_mass_kg"] = np.array([1.0, 2.0, 4.0])
        u = h5["u"][()]
    paths = make_figures(tmp_path)
    assert "effort.png" in [p.name for p in paths]
    effort = drawn(tmp_path)["effort.png"]
    spent = np.linalg.norm(u, axis=2).sum(axis=0) * 10.0 / np.array([1.0, 2.0, 4.0])
    assert effort["axes"][0]["series"] == [f"follower {i}: {dv:.4g} m/s" for i, dv in zip(FOLLOWER_IDS, spent)]
    assert effort["axes"][0]["ylabel"] == "delta-v spent [m/s]"

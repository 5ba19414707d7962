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
    "min_distance.png",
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
    formation = figures["formation_3d.png"]["axes"]
    # the paper's frame in 3-D, each axis with its sense (x = y cross z points against the motion),
    # and the radial / along-track / normal planes beside it
    assert formation[0]["xlabel"] == "x [m] (+: against the motion)" and formation[0]["ylabel"] == "y [m] (+: radial, up)"
    assert [(a["title"], a["xlabel"], a["ylabel"]) for a in formation[1:]] == [
        ("in plane", "along-track T = -x [m] (+: ahead)", "radial R = y [m] (+: up)"),
        ("along-track and normal", "along-track T = -x [m] (+: ahead)", "normal N = z [m]"),
        ("cross-track plane", "normal N = z [m]", "radial R = y [m] (+: up)")]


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
    from sff.scenarios.report.figures import MAX_PANELS, plot_link_delays, plot_thrust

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


def write_scenario(run_dir, rho_m=(100.0, 100.0, 250.0)):
    """The parts of a resolved scenario.toml the formation figure reads: the orbit, each follower's desired motion."""
    followers = "".join(f"[[follower]]\nid = {i + 1}\ndesired = {{ kind = \"pco\", rho_m = {rho}, phase_deg = {120 * i} }}\n"
                        for i, rho in enumerate(rho_m))
    (run_dir / "scenario.toml").write_text(f"name = \"synthetic\"\n[orbit]\nradius_m = 7.0e6\nmu_m3_s2 = 3.986e14\n{followers}")


def test_the_desired_relative_orbits_are_whole_closed_curves_one_per_radius(tmp_path):
    """A run of 60 s flies a small arc of a 97-minute relative orbit: the figure draws the whole
    orbit of each distinct desired motion (a pco's phase only moves a follower along its curve)."""
    from sff.scenarios.report.figures import desired_orbits

    assert desired_orbits(tmp_path) is None  # no scenario.toml: the recorded desired path only
    write_scenario(tmp_path)
    orbits = desired_orbits(tmp_path)
    assert len(orbits) == 2  # radii 100 and 250 m; the two of 100 m share a curve
    for curve, rho in zip(orbits, (100.0, 250.0)):
        np.testing.assert_allclose(curve[0], curve[-1], atol=1e-6 * rho)  # closed: one whole period
        span = curve.max(axis=0) - curve.min(axis=0)
        np.testing.assert_allclose(span, [2 * rho, rho, 2 * rho], rtol=1e-3)  # x = -rho cos, y = rho/2 sin, z = rho sin
    write_results(tmp_path)
    make_figures(tmp_path)
    formation = drawn(tmp_path)["formation_3d.png"]["axes"]
    assert formation[0]["lines"] == 2 and all(a["lines"] == 3 for a in formation[1:])  # 2 orbits (+ the leader in 2-D)


def test_a_swarm_figures_show_spread_not_a_line_per_follower(tmp_path):
    """Beyond MAX_PANELS followers |s|, the network's terms, its activity and the effort are bands
    (median, 5-95 %, the worst named); the latency histogram of 2,000 links is one, the slowest named."""
    from sff.scenarios.report.figures import (
        MAX_PANELS,
        plot_effort,
        plot_network,
        plot_sliding,
        plot_transport_latency,
        read_results,
    )

    n, steps = MAX_PANELS + 28, 40
    rng = np.random.default_rng(2)
    with h5py.File(tmp_path / "results.h5", "w") as h5:
        for name in ("q", "v", "q_des", "v_des", "u", "s", "f_true", "f_hat"):
            h5[name] = rng.normal(size=(steps, n, 3))
        h5["t"] = np.arange(steps) * 0.1
        h5["weights_norm"] = rng.random((steps, n))
        h5["nn_active"] = (rng.random((steps, n)) > 0.5).astype(np.int8)
        h5.attrs.update(follower_ids=np.arange(1, n + 1), dt_s=0.1, true_mass_kg=np.ones(n), scenario="big")
    data = read_results(tmp_path / "results.h5")
    plot_sliding(data, tmp_path / "sliding.png")
    plot_network(data, tmp_path / "network.png")
    plot_effort(data, tmp_path / "effort.png")
    latency = [{"name": f"{i}->{i % n + 1}", "transport_latency_s": rng.random(30) * (2e-3 if i == 7 else 1e-4)}
               for i in range(1, 2 * n + 1)]
    plot_transport_latency(latency, "big", tmp_path / "transport_latency.png")
    figures = json.loads((tmp_path / "figures.json").read_text())
    sliding, network, effort = (figures[f"{k}.png"]["axes"] for k in ("sliding", "network", "effort"))
    worst = int(np.argmax(np.linalg.norm(data["s"][-1], axis=1))) + 1
    assert sliding[0]["series"][:2] == ["median", f"worst: follower {worst} "
                                        f"({np.linalg.norm(data['s'][-1, worst - 1]):.3g} m at the end)"]
    assert all(a["lines"] <= 3 for a in sliding + network + effort)  # never a line per follower
    assert sliding[2]["ylabel"] == "NN active" and network[1]["ylabel"] == r"$\mu_i$ (15)"
    assert [t.split(":")[0] for t in network[0]["legend"]] == [r"$|F_i|$", r"$|W_i\zeta|$", r"$|F_i - W_i\zeta|$"]
    assert effort[0]["series"][-1].startswith("all followers: ")
    (histogram,) = figures["transport_latency.png"]["axes"]
    assert histogram["series"][0].startswith(f"all {2 * n} links: median ")
    assert histogram["series"][1].startswith("slowest link 7->8: p99 ")
    assert histogram["xscale"] == "log" and histogram["yscale"] == "log"  # fractions slower than x: tails stay visible
    # Followers in two processes: the messages that never left theirs are a curve of their own.
    half = {fid: "agents-a" if fid <= n // 2 else "agents-b" for fid in range(1, n + 1)}
    ring = [(i, i % n + 1) for i in range(1, n + 1)] + [(i % n + 1, i) for i in range(1, n + 1)]
    split = [{"name": f"{a}->{b}", "from": a, "to": b,
              "transport_latency_s": np.zeros(30) if half[a] == half[b] else 1e-4 + rng.random(30) * 1e-3}
             for a, b in ring]
    plot_transport_latency(split, "big", tmp_path / "split.png", process_of=half)
    (curves,) = json.loads((tmp_path / "figures.json").read_text())["split.png"]["axes"]
    assert curves["series"][0].startswith("4 links between processes: median ")
    assert curves["series"][1].startswith("slowest link ")
    assert curves["series"][2] == (f"{2 * n - 4} links within a process (never on the wire): median 0 us, p99 0 us "
                                   "(left of the axis)")


def test_an_interrupted_figure_leaves_no_broken_file(tmp_path, monkeypatch):
    """A Ctrl-C inside savefig (a 1,000-follower figure takes seconds) must not leave half a PNG:
    the figures drawn before it stay, the one being written never takes a PNG's name."""
    from matplotlib.figure import Figure

    write_results(tmp_path)
    real_savefig, saved = Figure.savefig, []

    def interrupted_at_the_third(self, fname, **kwargs):
        if len(saved) == 2:
            __import__("pathlib").Path(fname).write_bytes(b"\x89PNG half")
            raise KeyboardInterrupt
        saved.append(fname)
        return real_savefig(self, fname, **kwargs)

    monkeypatch.setattr(Figure, "savefig", interrupted_at_the_third)
    with pytest.raises(KeyboardInterrupt):
        make_figures(tmp_path)
    left = sorted(p.name for p in (tmp_path / "figures").iterdir())
    assert left == ["figures.json", "position_error.png", "velocity_error.png"]
    assert all((tmp_path / "figures" / n).read_bytes()[:8] == PNG_SIGNATURE for n in left[1:])


@pytest.mark.parametrize("n", [3, 40])
def test_the_navigation_figure_shows_estimate_and_measurement_errors_and_the_nees(tmp_path, n):
    """figures/navigation.png: |q_est - q| beside |q_nav - q|, the velocity's, and the NEES with its
    chi-square bounds; a line per follower for a few, bands (median, 5-95 %, the worst named) for many."""
    from sff.scenarios.report.figures import plot_navigation, read_results

    steps = 30
    rng = np.random.default_rng(3)
    with h5py.File(tmp_path / "results.h5", "w") as h5:
        for name in ("q", "v", "q_des", "v_des", "u", "s"):
            h5[name] = rng.normal(size=(steps, n, 3))
        h5["q_nav"] = h5["q"][()] + 0.01 * rng.normal(size=(steps, n, 3))
        h5["v_nav"] = h5["v"][()]  # exact: nothing to draw for the measured velocity
        h5["q_est"] = h5["q"][()] + 0.001 * rng.normal(size=(steps, n, 3))
        h5["v_est"] = h5["v"][()] + 0.001 * rng.normal(size=(steps, n, 3))
        h5["nees"] = rng.chisquare(6, size=(steps, n))
        h5["t"] = np.arange(steps) * 0.1
        h5.attrs.update(follower_ids=np.arange(1, n + 1), scenario="nav")
    plot_navigation(read_results(tmp_path / "results.h5"), tmp_path / "navigation.png")
    position, velocity, nees = json.loads((tmp_path / "figures.json").read_text())["navigation.png"]["axes"]
    assert nees["ylabel"] == "NEES (6 dof)" and nees["yscale"] == "log"
    if n == 3:
        assert len(position["series"]) == 6 and position["series"][0].startswith("measurement |q_nav - q|, follower 1")
        assert len(velocity["series"]) == 3 and velocity["series"][0].startswith("estimate")
    else:
        assert all(a["lines"] <= 5 for a in (position, velocity, nees))  # medians, worsts, the bounds: never one per follower
        assert position["bands"] == [f"measurement: 5-95 % of {n} followers", f"estimate: 5-95 % of {n} followers"]
        with h5py.File(tmp_path / "results.h5") as h5:
            worst = int(np.argmax(np.linalg.norm(h5["q_est"][-1] - h5["q"][-1], axis=1))) + 1
        assert f"estimate: worst: follower {worst} " in " ".join(position["series"])

"""Network emulation of the sliding-variable links (bus.network), its `[network]` schema, loader,
start-up checks and its use by the in-process reference simulation.

Lockstep semantics (DESIGN.md): a message sent at step k (t = k dt) with imposed delay T is
visible from the first step k' with t_k' >= t + T; lost messages are never delivered; duplicate
copies are discarded and counted; the receiver uses the newest delivered message by send step and
(0, 0, 0) before the first delivery; a partition drops messages sent or due inside
[start_s, end_s); everything is deterministic given (seed, sender, receiver, seq).
"""

from __future__ import annotations

import copy
import math
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
import tomli_w
from scipy.stats import truncnorm

from sff.bus import network as net
from sff.bus.network import (
    BernoulliLoss,
    ConstantDelay,
    DrawStream,
    GilbertElliottLoss,
    JitterDelay,
    LinkModel,
    LinkReceiver,
    NoDelay,
    NoLoss,
    SinusoidDelay,
    TraceDelay,
    Window,
    delivery_step,
    read_trace,
)
from sff.scenarios.launch.reference import simulate
from sff.scenarios.spec.checks import delay_rate_bound, scenario_warnings
from sff.scenarios.spec.loader import ScenarioError, dump_scenario, load_scenario, load_scenario_text
from sff.scenarios.spec.model import build_link_model, directed_links
from sff.scenarios.spec.schema import LinkOverride, LinkSpec, Network

REPO = Path(__file__).resolve().parents[2]
PAPER = tomllib.loads((REPO / "scenarios" / "spec" / "presets" / "paper.toml").read_text(encoding="utf-8"))
N = 20000  # messages for the statistical checks
DT = 0.01
ZERO = (0.0, 0.0, 0.0)

# The delays (51) of paper-delay.toml: (sender, receiver) -> (c_s, amplitude_s, omega_rad_s).
PAPER_DELAYS = {
    (1, 2): (1.0, -0.2, 0.2), (2, 1): (1.0, -0.2, 0.2),
    (1, 3): (1.5, -0.2, 0.1), (3, 1): (1.5, -0.2, 0.1),
    (2, 3): (1.0, -0.3, 0.1), (3, 2): (1.0, -0.3, 0.1),
}


# --------------------------------------------------------------------------------------------
# helpers


def streams(seed: int = 7, sender: int = 1, receiver: int = 2) -> dict[str, DrawStream]:
    return {
        "delay": DrawStream(seed, sender, receiver, net.DELAY),
        "loss": DrawStream(seed, sender, receiver, net.LOSS),
        "duplicate_draws": DrawStream(seed, sender, receiver, net.DUPLICATE),
        "reorder_draws": DrawStream(seed, sender, receiver, net.REORDER),
        "duplicate_delay_draws": DrawStream(seed, sender, receiver, net.DUPLICATE_DELAY),
    }


def link(delay=None, loss=None, seed: int = 7, sender: int = 1, receiver: int = 2, **kw) -> LinkModel:
    """A link of the "send" convention unless ``reference="receive"`` is given."""
    kw.setdefault("reference", "send")
    s = streams(seed, sender, receiver)
    return LinkModel(
        sender, receiver,
        delay=NoDelay() if delay is None else delay,
        loss=NoLoss() if loss is None else loss,
        duplicate_draws=s["duplicate_draws"], reorder_draws=s["reorder_draws"],
        duplicate_delay_draws=s["duplicate_delay_draws"], **kw,
    )


def value_of(k: int) -> tuple:
    """The value sent at step k; never equal to the initial (0, 0, 0)."""
    return (k + 1.0, -2.0 * k, 0.5)


def drive(model: LinkModel, steps: int, send_steps: int | None = None, dt: float = DT):
    """Send one message per step (seq = send step) for send_steps steps, advance to every step
    in turn; returns the receiver, the values in use and their send steps, per step."""
    send_steps = steps if send_steps is None else send_steps
    rx = LinkReceiver(model, dt)
    in_use, in_use_step = [], []
    for k in range(steps):
        if k < send_steps:
            rx.receive(k, k, k * dt, value_of(k), 0.0)
        in_use.append(rx.advance_to(k))
        in_use_step.append(rx.value_send_step)
    return rx, in_use, in_use_step


def steps_for(delay_s: float, dt: float = DT) -> int:
    """Independent oracle: the smallest m >= 0 with m dt >= T (up to a femtosecond)."""
    m = 0
    while m * dt < delay_s - 1e-12:
        m += 1
    return m


def oracle_in_use(due: dict[int, int | None], steps: int) -> list[int]:
    """Send step of the value in use at each step: the newest seq with due <= k, else -1."""
    best, out = -1, []
    by_step: dict[int, list[int]] = {}
    for s, d in due.items():
        if d is not None:
            by_step.setdefault(d, []).append(s)
    for k in range(steps):
        for s in by_step.get(k, []):
            best = max(best, s)
        out.append(best)
    return out


def expected_values(send_steps: list[int]) -> list[tuple]:
    return [ZERO if s < 0 else value_of(s) for s in send_steps]


def loss_runs(lost: np.ndarray) -> np.ndarray:
    """Lengths of the runs of consecutive losses."""
    padded = np.concatenate(([0], lost.astype(np.int8), [0]))
    edges = np.diff(padded)
    return np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)


def paper(network: dict | None = None, **sections) -> dict:
    data = copy.deepcopy(PAPER)
    if network is not None:
        data["network"] = network
    for name, values in sections.items():
        data.setdefault(name, {}).update(values)
    return data


def write_scenario(folder: Path, data: dict, files: dict[str, str] | None = None, name: str = "s.toml") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for rel, text in (files or {}).items():
        (folder / rel).parent.mkdir(parents=True, exist_ok=True)
        (folder / rel).write_text(text, encoding="utf-8")
    path = folder / name
    path.write_text(tomli_w.dumps(data), encoding="utf-8")
    return path


def load_error(path: Path) -> str:
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    return str(info.value)


# --------------------------------------------------------------------------------------------
# 1. delivery_step


@pytest.mark.parametrize("k", [0, 1, 17, 12345])
def test_zero_delay_is_delivered_at_the_send_step(k):
    assert delivery_step(k, 0.0, DT) == k
    assert delivery_step(k, 0.0, 0.1) == k


def test_negative_delay_is_treated_as_zero():
    assert delivery_step(5, -0.3, DT) == 5


@pytest.mark.parametrize("dt", [0.01, 0.1, 0.001, 0.005, 0.02])
def test_delay_an_exact_multiple_of_dt_is_robust_to_float_rounding(dt):
    # 0.03 / 0.01 = 2.9999999999999996 in floating point, 0.07 / 0.01 = 7.000000000000001, ...
    for m in range(0, 301):
        delay = float(f"{m * dt:.10g}")  # the decimal a user would write, e.g. 0.03
        for k in (0, 1, 99, 4321, 99999):
            assert delivery_step(k, delay, dt) == k + m, (dt, m, k, delay)
    for k in range(20000):
        assert delivery_step(k, 0.03, 0.01) == k + 3


@pytest.mark.parametrize("m", [0, 1, 3, 7, 50, 150])
def test_delay_slightly_above_a_multiple_is_delivered_one_step_later(m):
    for excess in (1e-6, 1e-4, 0.5 * DT, 0.999 * DT):
        assert delivery_step(10, m * DT + excess, DT) == 10 + m + 1, (m, excess)


def test_delivery_step_matches_the_definition_for_arbitrary_delays():
    rng = np.random.default_rng(3)
    for delay in rng.uniform(0.0, 2.0, 2000):
        k = int(rng.integers(0, 10000))
        d = delivery_step(k, float(delay), DT)
        assert (d - k) * DT >= delay - 1e-12  # visible no earlier than t + T
        assert (d - k - 1) * DT < delay  # and at the first such step
        assert d - k == steps_for(float(delay))


# --------------------------------------------------------------------------------------------
# 2. delay models


def test_no_and_constant_delay():
    assert NoDelay().delay_s(3.0, 5) == 0.0
    c = ConstantDelay(0.25)
    assert all(c.delay_s(t, s) == 0.25 for t, s in [(0.0, 0), (10.0, 3), (1e5, 99999)])
    assert NoDelay().max_rate == 0.0 and c.max_rate == 0.0


@pytest.mark.parametrize("c, a, w, phi", [(1.0, -0.2, 0.2, 0.0), (1.5, 0.2, 0.1, 0.7), (0.3, 0.3, 2.0, -1.0)])
def test_sinusoid_delay_is_c_plus_a_sin(c, a, w, phi):
    d = SinusoidDelay(c, a, w, phi)
    for t in np.linspace(0.0, 200.0, 777):
        assert d.delay_s(float(t), 0) == pytest.approx(c + a * math.sin(w * t + phi), abs=1e-12)
    assert d.max_rate == pytest.approx(abs(a * w))


def test_sinusoid_max_rate_bounds_the_numerical_derivative():
    d = SinusoidDelay(1.0, -0.3, 0.4, 0.2)
    t = np.linspace(0.0, 100.0, 100001)
    values = np.array([d.delay_s(float(x), 0) for x in t])
    slope = np.max(np.abs(np.diff(values) / np.diff(t)))
    assert slope <= d.max_rate + 1e-9
    assert slope == pytest.approx(0.12, rel=1e-3)


def jitter_values(distribution, a, b, seed=7, sender=1, receiver=2, n=N):
    d = JitterDelay(distribution, a, b, DrawStream(seed, sender, receiver, net.DELAY))
    return np.array([d.delay_s(0.01 * s, s) for s in range(n)])


@pytest.mark.parametrize("low, high", [(0.0, 0.2), (0.05, 0.15), (1.0, 3.0)])
def test_uniform_jitter_in_range_with_the_right_mean(low, high):
    v = jitter_values("uniform", low, high)
    assert v.min() >= low and v.max() <= high
    sigma = (high - low) / math.sqrt(12 * N)
    assert abs(v.mean() - (low + high) / 2) < 5 * sigma
    # it really spreads over the interval
    assert v.min() < low + 0.01 * (high - low) and v.max() > high - 0.01 * (high - low)


@pytest.mark.parametrize("mean, std", [(0.1, 0.02), (0.02, 0.02), (0.0, 0.05), (-0.03, 0.02)])
def test_truncated_normal_jitter_non_negative_with_the_truncnorm_mean(mean, std):
    v = jitter_values("normal", mean, std)
    assert np.all(np.isfinite(v))
    assert v.min() >= 0.0
    dist = truncnorm((0.0 - mean) / std, np.inf, loc=mean, scale=std)
    assert abs(v.mean() - dist.mean()) < 5 * dist.std() / math.sqrt(N)
    assert abs(v.std() - dist.std()) < 0.05 * dist.std()


def test_truncated_normal_jitter_far_in_the_tail():
    mean, std = -0.09, 0.01
    v = jitter_values("normal", mean, std)
    assert np.all(np.isfinite(v)) and v.min() >= 0.0
    dist = truncnorm((0.0 - mean) / std, np.inf, loc=mean, scale=std)
    assert abs(v.mean() - dist.mean()) < 5 * dist.std() / math.sqrt(N)


@pytest.mark.parametrize("mu, sigma", [(math.log(0.05), 0.5), (-1.0, 1.0)])
def test_lognormal_jitter_median_is_exp_mu(mu, sigma):
    v = jitter_values("lognormal", mu, sigma)
    assert v.min() > 0.0 and np.all(np.isfinite(v))
    # the sample median of log v: std ~ 1.2533 sigma / sqrt(N)
    assert abs(math.log(np.median(v)) - mu) < 5 * 1.2533 * sigma / math.sqrt(N)
    assert abs(np.log(v).std() - sigma) < 0.05 * sigma


@pytest.mark.parametrize("distribution, a, b", [("uniform", 0.0, 0.2), ("normal", 0.1, 0.05), ("lognormal", -3.0, 0.4)])
def test_jitter_is_deterministic_per_seed_link_and_seq(distribution, a, b):
    first = jitter_values(distribution, a, b, n=6000)
    again = jitter_values(distribution, a, b, n=6000)
    assert np.array_equal(first, again)
    # order of access does not matter (indexed by seq, across block boundaries)
    d = JitterDelay(distribution, a, b, DrawStream(7, 1, 2, net.DELAY))
    for s in (5999, 4096, 4095, 0, 3000):
        assert d.delay_s(123.0, s) == first[s]
    for other in (jitter_values(distribution, a, b, sender=2, receiver=1, n=6000),
                  jitter_values(distribution, a, b, sender=1, receiver=3, n=6000),
                  jitter_values(distribution, a, b, seed=8, n=6000)):
        assert not np.array_equal(first, other)
        assert np.mean(first == other) < 0.01
    assert JitterDelay(distribution, a, b, DrawStream(7, 1, 2, net.DELAY)).max_rate == math.inf


def test_draw_streams_differ_by_purpose_and_are_uniform():
    values = {p: np.array([DrawStream(1, 2, 3, p)[n] for n in range(5000)]) for p in range(5)}
    for p, v in values.items():
        assert v.min() >= 0.0 and v.max() < 1.0
        assert abs(v.mean() - 0.5) < 5 / math.sqrt(12 * 5000)
        for q in range(p):
            assert not np.array_equal(v, values[q])


# --------------------------------------------------------------------------------------------
# 3. traces


TRACE = TraceDelay(np.array([0.0, 1.0, 2.0]), np.array([0.1, 0.3, 0.2]))


def test_trace_interpolates_linearly():
    assert TRACE.delay_s(0.0, 0) == pytest.approx(0.1)
    assert TRACE.delay_s(0.5, 0) == pytest.approx(0.2)
    assert TRACE.delay_s(1.0, 0) == pytest.approx(0.3)
    assert TRACE.delay_s(1.25, 0) == pytest.approx(0.275)
    assert TRACE.delay_s(2.0, 0) == pytest.approx(0.2)
    assert TRACE.max_rate == pytest.approx(0.2)


def test_trace_holds_the_last_value_after_its_end():
    hold = TraceDelay(TRACE.times_s, TRACE.delays_s, "hold")
    for t in (2.0, 2.5, 3.7, 100.0):
        assert hold.delay_s(t, 0) == pytest.approx(0.2)


def test_trace_loops():
    loop = TraceDelay(TRACE.times_s, TRACE.delays_s, "loop")
    for t in np.linspace(0.01, 1.99, 50):  # away from the seam t = end, where hold and wrap meet
        for period in (1, 2, 7):
            assert loop.delay_s(float(t) + 2.0 * period, 0) == pytest.approx(TRACE.delay_s(float(t), 0), abs=1e-9)
    assert loop.delay_s(2.5, 0) == pytest.approx(0.2)
    assert loop.delay_s(3.5, 0) == pytest.approx(0.25)


def test_trace_loop_with_a_late_start_wraps_onto_its_own_span():
    loop = TraceDelay(np.array([1.0, 3.0]), np.array([0.0, 0.2]), "loop")
    assert loop.delay_s(0.0, 0) == pytest.approx(0.0)  # before the start: the first value
    assert loop.delay_s(2.0, 0) == pytest.approx(0.1)
    assert loop.delay_s(4.0, 0) == pytest.approx(0.1)  # 4 -> 1 + (3 % 2) = 2
    assert loop.delay_s(6.5, 0) == pytest.approx(0.15)  # 6.5 -> 1 + (5.5 % 2) = 2.5


def test_read_trace_without_header(tmp_path):
    path = tmp_path / "t.csv"
    path.write_text("0,0.1\n0.5,0.2\n2,0.15\n")
    times, delays = read_trace(path)
    assert times.tolist() == [0.0, 0.5, 2.0]
    assert delays.tolist() == [0.1, 0.2, 0.15]


def test_read_trace_with_header_comments_and_blank_lines(tmp_path):
    path = tmp_path / "t.csv"
    path.write_text("# measured on the testbed\ntime_s,delay_s\n\n0.0, 0.05\n# a comment\n1.0, 0.07\n3.0,0.06\n")
    times, delays = read_trace(path)
    assert times.tolist() == [0.0, 1.0, 3.0]
    assert delays.tolist() == [0.05, 0.07, 0.06]


@pytest.mark.parametrize("content, fragment", [
    (None, "cannot read"),
    ("", "no (time, delay) rows"),
    ("time_s,delay_s\n# nothing\n", "no (time, delay) rows"),
    ("0,0.1\n2,0.1\n1,0.2\n", "strictly increasing (data row 3"),
    ("0,0.1\n1,0.1\n1,0.2\n", "strictly increasing"),
    ("0,0.1\n1,abc\n", "data row 2"),
    ("time_s,delay_s\n0,0.1\nx,0.2\n", "expected two numbers"),
    ("0,0.1\n1\n", "expected two numbers"),
    ("0,0.1\n1,-0.2\n", "delays must be >= 0"),
    ("0,0.1\n1,nan\n", "finite"),
])
def test_read_trace_errors(tmp_path, content, fragment):
    path = tmp_path / "t.csv"
    if content is not None:
        path.write_text(content)
    with pytest.raises(ValueError) as info:
        read_trace(path)
    assert fragment in str(info.value)
    assert str(path) in str(info.value)


# --------------------------------------------------------------------------------------------
# 4. loss models


def lost_array(model, n=N) -> np.ndarray:
    return np.array([model.lost(s) for s in range(n)])


@pytest.mark.parametrize("p", [0.1, 0.5])
def test_bernoulli_rate(p):
    lost = lost_array(BernoulliLoss(p, DrawStream(3, 1, 2, net.LOSS)))
    assert abs(lost.mean() - p) < 5 * math.sqrt(p * (1 - p) / N)
    assert BernoulliLoss(p, DrawStream(3, 1, 2, net.LOSS)).expected_rate == p


def test_bernoulli_extremes():
    assert not lost_array(BernoulliLoss(0.0, DrawStream(3, 1, 2, net.LOSS)), 5000).any()
    assert lost_array(BernoulliLoss(1.0, DrawStream(3, 1, 2, net.LOSS)), 5000).all()
    assert not lost_array(NoLoss(), 100).any()


GE = dict(p_gb=0.05, p_bg=0.2, loss_good=0.0, loss_bad=1.0)


def ge(seed=3, sender=1, receiver=2, **kw) -> GilbertElliottLoss:
    params = {**GE, **kw}
    return GilbertElliottLoss(params["p_gb"], params["p_bg"], params["loss_good"], params["loss_bad"],
                              DrawStream(seed, sender, receiver, net.LOSS))


@pytest.mark.parametrize("params", [GE, dict(p_gb=0.02, p_bg=0.3, loss_good=0.01, loss_bad=0.8)])
def test_gilbert_elliott_long_run_rate(params):
    model = ge(**params)
    n = 60000
    lost = lost_array(model, n)
    bad = params["p_gb"] / (params["p_gb"] + params["p_bg"])
    assert model.expected_rate == pytest.approx((1 - bad) * params["loss_good"] + bad * params["loss_bad"])
    # the chain is correlated: inflate the binomial variance by (1 + lambda) / (1 - lambda)
    lam = 1 - params["p_gb"] - params["p_bg"]
    sigma = math.sqrt(model.expected_rate * (1 - model.expected_rate) * (1 + lam) / (1 - lam) / n)
    assert abs(lost.mean() - model.expected_rate) < 5 * sigma


def test_gilbert_elliott_is_burstier_than_bernoulli_at_the_same_rate():
    model = ge()
    lost_ge = lost_array(model)
    lost_b = lost_array(BernoulliLoss(model.expected_rate, DrawStream(3, 1, 2, net.LOSS)))
    run_ge, run_b = loss_runs(lost_ge).mean(), loss_runs(lost_b).mean()
    assert run_b == pytest.approx(1 / (1 - model.expected_rate), rel=0.1)
    assert run_ge == pytest.approx(1 / GE["p_bg"], rel=0.15)  # a bad spell lasts 1/p_bg messages
    assert run_ge > 2.5 * run_b


def test_gilbert_elliott_extremes():
    assert not lost_array(ge(p_gb=0.0), 3000).any()  # never leaves the good state
    assert lost_array(ge(p_gb=1.0, p_bg=0.0), 3000)[1:].all()  # absorbed in the bad state


def test_gilbert_elliott_is_deterministic_and_order_independent():
    first = lost_array(ge(), 8000)
    assert np.array_equal(first, lost_array(ge(), 8000))
    shuffled = ge()
    order = np.random.default_rng(0).permutation(8000)
    assert all(shuffled.lost(int(s)) == first[s] for s in order)
    assert not np.array_equal(first, lost_array(ge(seed=4), 8000))
    assert not np.array_equal(first, lost_array(ge(sender=2, receiver=1), 8000))


# --------------------------------------------------------------------------------------------
# 5. LinkReceiver


def test_constant_delay_delivers_exactly_five_steps_later():
    rx, in_use, in_use_step = drive(link(ConstantDelay(0.05)), 300)
    assert not rx.ideal
    for k in range(300):
        if k < 5:
            assert in_use[k] == ZERO and in_use_step[k] == -1
        else:
            assert in_use[k] == value_of(k - 5) and in_use_step[k] == k - 5
    r = rx.report()
    assert np.array_equal(r["delivered_step"] - r["delivered_send_step"], np.full(295, 5))
    assert np.allclose(r["imposed_delay_s"], 0.05)


def test_delay_scale_multiplies_the_imposed_delay():
    rx, _, in_use_step = drive(link(ConstantDelay(0.05), delay_scale=2.0), 100)
    assert in_use_step[9] == -1 and in_use_step[10] == 0 and in_use_step[99] == 89
    assert np.allclose(rx.report()["imposed_delay_s"], 0.1)
    assert link(ConstantDelay(0.05), delay_scale=0.0).is_ideal


@pytest.mark.parametrize("delay", [
    SinusoidDelay(0.3, -0.2, 0.5, 0.0),
    SinusoidDelay(0.05, 0.045, 3.0, 1.0),
    JitterDelay("uniform", 0.0, 0.2, DrawStream(7, 1, 2, net.DELAY)),
    JitterDelay("normal", 0.05, 0.03, DrawStream(7, 1, 2, net.DELAY)),
    JitterDelay("lognormal", math.log(0.04), 0.6, DrawStream(7, 1, 2, net.DELAY)),
], ids=["sinusoid-slow", "sinusoid-fast", "uniform", "normal", "lognormal"])
def test_measured_delay_is_the_imposed_delay_rounded_up_to_a_step(delay):
    steps = 3000
    model = link(delay)
    rx, in_use, in_use_step = drive(model, steps)
    r = rx.report()
    imposed = r["imposed_delay_s"]
    for s in range(steps):
        assert imposed[s] == pytest.approx(delay.delay_s(s * DT, s), abs=1e-15)
    if isinstance(delay, SinusoidDelay):
        t = np.arange(steps) * DT
        assert np.allclose(imposed, delay.c_s + delay.amplitude_s * np.sin(delay.omega_rad_s * t + delay.phase_rad))
    send = r["delivered_send_step"]
    measured = (r["delivered_step"] - send) * DT
    excess = measured - imposed[send]
    assert len(send) > 0.9 * steps
    assert excess.min() >= -1e-9 and excess.max() < DT
    # the value in use is the newest delivered one (oracle from the imposed delays)
    due = {s: s + steps_for(float(imposed[s])) for s in range(steps)}
    expected = oracle_in_use(due, steps)
    assert in_use_step == expected
    assert in_use == expected_values(expected)
    assert all(b >= a for a, b in zip(in_use_step, in_use_step[1:]))


def test_lost_messages_are_never_delivered_and_the_value_is_held():
    steps = 2000
    model = link(ConstantDelay(0.02), BernoulliLoss(0.3, DrawStream(7, 1, 2, net.LOSS)))
    rx, in_use, in_use_step = drive(model, steps)
    r = rx.report()
    lost = {s for s in range(steps) if model.loss.lost(s)}
    assert 0.25 * steps < len(lost) < 0.35 * steps
    assert set(r["delivered_send_step"].tolist()).isdisjoint(lost)
    assert set(r["delivered_send_step"].tolist()) == set(range(steps - 2)) - lost
    assert [s for s in range(steps) if r["fate"][s] == 1] == sorted(lost)
    expected = oracle_in_use({s: None if s in lost else s + 2 for s in range(steps)}, steps)
    assert in_use_step == expected and in_use == expected_values(expected)
    # after a loss the value in use stays the previous one
    for k in range(3, steps):
        if (k - 2) in lost:
            assert in_use[k] == in_use[k - 1]


def test_everything_lost_keeps_the_initial_value():
    rx, in_use, _ = drive(link(ConstantDelay(0.01), BernoulliLoss(1.0, DrawStream(7, 1, 2, net.LOSS))), 200)
    assert all(v == ZERO for v in in_use)
    assert len(rx.report()["delivered_step"]) == 0


@pytest.mark.parametrize("delay", [ConstantDelay(0.03), JitterDelay("uniform", 0.0, 0.1, DrawStream(7, 1, 2, net.DELAY))],
                         ids=["constant", "uniform"])
def test_duplicates_are_discarded_and_change_nothing(delay):
    steps = 1000
    base_rx, base_values, base_steps = drive(link(delay, duplicate_p=0.0), steps + 10, send_steps=steps)
    rx, values, in_use_step = drive(link(delay, duplicate_p=1.0), steps + 10, send_steps=steps)
    r, base = rx.report(), base_rx.report()
    assert values == base_values and in_use_step == base_steps
    assert np.all(r["fate"] == 2) and np.all(base["fate"] == 0)
    assert sorted(r["delivered_send_step"].tolist()) == list(range(steps))  # each seq once
    assert np.array_equal(r["delivered_send_step"], base["delivered_send_step"])
    assert np.array_equal(r["delivered_step"], base["delivered_step"])
    assert r["duplicates_discarded"] == steps  # every copy has arrived by step steps + 9
    assert base["duplicates_discarded"] == 0


def test_some_duplicates_are_counted():
    steps = 4000
    model = link(ConstantDelay(0.02), duplicate_p=0.25)
    rx, values, _ = drive(model, steps + 10, send_steps=steps)
    r = rx.report()
    copies = int(np.sum(r["fate"] == 2))
    assert abs(copies / steps - 0.25) < 5 * math.sqrt(0.25 * 0.75 / steps)
    assert r["duplicates_discarded"] == copies
    assert len(r["delivered_step"]) == steps == len(set(r["delivered_send_step"].tolist()))
    assert values == drive(link(ConstantDelay(0.02)), steps + 10, send_steps=steps)[1]


def test_reordered_messages_never_roll_the_value_back():
    steps = 3000
    model = link(ConstantDelay(0.01), reorder_p=0.2, reorder_extra_s=0.05)
    rx, in_use, in_use_step = drive(model, steps)
    r = rx.report()
    held = [s for s in range(steps) if model.reorder_draws[s] < 0.2]
    assert np.allclose(r["imposed_delay_s"][held], 0.06)
    assert all(b >= a for a, b in zip(in_use_step, in_use_step[1:]))
    # a held-back message arrives after the next ones: counted as out of order, not used
    send = r["delivered_send_step"].tolist()
    running, overtaken = -1, 0
    for s in send:
        if s < running:
            overtaken += 1
        running = max(running, s)
    assert overtaken > 0.1 * steps
    assert r["out_of_order"] == overtaken
    assert len(send) == len(set(send))
    expected = oracle_in_use({s: s + steps_for(float(r["imposed_delay_s"][s])) for s in range(steps)}, steps)
    assert in_use_step == expected and in_use == expected_values(expected)


def test_no_reordering_no_out_of_order():
    rx, _, _ = drive(link(SinusoidDelay(0.3, 0.2, 0.5)), 2000)
    assert rx.report()["out_of_order"] == 0


def test_partition_window():
    steps = 400
    model = link(ConstantDelay(0.3), partitions=[Window(1.0, 2.0)])
    rx, in_use, in_use_step = drive(model, steps)
    r = rx.report()
    delivered_times = r["delivered_step"] * DT
    sent_times = r["delivered_send_step"] * DT
    assert not np.any((delivered_times >= 1.0 - 1e-9) & (delivered_times < 2.0 - 1e-9))
    assert not np.any((sent_times >= 1.0 - 1e-9) & (sent_times < 2.0 - 1e-9))
    # sent before 0.7 s: due before 1 s; sent in [0.7, 2): dropped; from 2 s on: delivered again
    assert r["delivered_send_step"].tolist() == list(range(70)) + list(range(200, steps - 30))
    assert np.all(r["fate"][70:200] == 1) and np.all(r["fate"][:70] == 0) and np.all(r["fate"][200:] == 0)
    for k in range(99, 230):
        assert in_use_step[k] == 69  # the last message before the window is held through it
    assert in_use_step[230] == 200 and in_use[230] == value_of(200)
    assert in_use_step[-1] == steps - 31


def test_message_outlasting_the_window_is_delivered():
    # sent at 0.9 s with a delay 0.5 s: due at 1.4 s, after the window [1.0, 1.2)
    model = link(ConstantDelay(0.5), partitions=[Window(1.0, 1.2)])
    rx, _, _ = drive(model, 200)
    delivered = set(rx.report()["delivered_send_step"].tolist())
    assert set(range(50, 70)).isdisjoint(delivered) and set(range(100, 120)).isdisjoint(delivered)
    assert {49, 70, 99, 120, 149} <= delivered


def test_ideal_link_delivers_at_the_send_step():
    model = link()
    assert model.is_ideal
    rx, in_use, in_use_step = drive(model, 500)
    r = rx.report()
    assert rx.ideal
    assert np.array_equal(r["delivered_step"], r["delivered_send_step"])
    assert in_use == [value_of(k) for k in range(500)] and in_use_step == list(range(500))
    assert np.all(r["imposed_delay_s"] == 0.0) and np.all(r["fate"] == 0)
    # a zero constant delay is not "ideal" but behaves identically
    rx0, in_use0, _ = drive(link(ConstantDelay(0.0)), 500)
    assert rx0.ideal and in_use0 == in_use  # a zero constant delay takes the ideal path too


@pytest.mark.parametrize("kw", [dict(loss=BernoulliLoss(0.1, DrawStream(0, 1, 2, net.LOSS))), dict(duplicate_p=0.1),
                                dict(reorder_p=0.1), dict(partitions=[Window(0.0, 1.0)]),
                                dict(delay=ConstantDelay(0.01))])
def test_any_impairment_makes_a_link_non_ideal(kw):
    assert not link(**kw).is_ideal


def test_report_arrays_are_consistent():
    steps = 1500
    model = link(JitterDelay("uniform", 0.0, 0.1, DrawStream(7, 1, 2, net.DELAY)),
                 BernoulliLoss(0.2, DrawStream(7, 1, 2, net.LOSS)),
                 duplicate_p=0.3, reorder_p=0.1, reorder_extra_s=0.05, partitions=[Window(5.0, 6.0)])
    rx, _, _ = drive(model, steps + 30, send_steps=steps)
    r = rx.report()
    assert (r["sender"], r["receiver"]) == (1, 2)
    for key in ("received_send_step", "imposed_delay_s", "transport_latency_s", "fate"):
        assert len(r[key]) == steps, key
    assert len(r["delivered_send_step"]) == len(r["delivered_step"]) == int(np.sum(r["fate"] != 1))
    assert r["duplicates_discarded"] == int(np.sum(r["fate"] == 2))
    assert np.array_equal(r["received_send_step"], np.arange(steps))
    assert np.all(r["delivered_step"] >= r["delivered_send_step"])
    assert np.all(np.diff(r["delivered_step"]) >= 0)
    assert set(np.unique(r["fate"]).tolist()) == {0, 1, 2}
    assert r["fate"].dtype == np.int8 and r["delivered_step"].dtype == np.int64


def test_receiver_is_deterministic():
    def run():
        model = link(JitterDelay("normal", 0.05, 0.03, DrawStream(7, 1, 2, net.DELAY)),
                     GilbertElliottLoss(0.05, 0.3, 0.0, 1.0, DrawStream(7, 1, 2, net.LOSS)),
                     duplicate_p=0.2, reorder_p=0.1)
        rx, values, _ = drive(model, 1000)
        return rx.report(), values

    (a, va), (b, vb) = run(), run()
    assert va == vb
    for key, value in a.items():
        assert np.array_equal(value, b[key]), key


# --------------------------------------------------------------------------------------------
# 6. schema and loader


def test_paper_delay_has_the_delays_51():
    s = load_scenario("paper-delay")
    assert s.controller.law == "nftsm-cnn-delay"
    assert len(s.network.link) == 6
    assert {(o.sender, o.receiver) for o in s.network.link} == set(PAPER_DELAYS)
    assert directed_links(s) == sorted(PAPER_DELAYS)
    for (j, i), (c, a, w) in PAPER_DELAYS.items():
        spec = s.network.link_spec(j, i).delay
        assert (spec.kind, spec.c_s, spec.amplitude_s, spec.omega_rad_s, spec.phase_rad) == ("sinusoid", c, a, w, 0.0)
        model = build_link_model(s, j, i)
        assert isinstance(model.delay, SinusoidDelay)
        for t in (0.0, 7.3, 31.4):
            assert model.imposed_delay_s(t, 0) == pytest.approx(c + a * math.sin(w * t))
        assert delay_rate_bound(s, j, i) == pytest.approx(abs(a * w))


def test_paper_has_ideal_links():
    s = load_scenario("paper")
    assert s.network == Network()
    assert all(build_link_model(s, j, i).is_ideal for j, i in directed_links(s))


def test_link_spec_merges_overrides_on_the_default():
    network = Network.model_validate({
        "default": {"loss": {"kind": "bernoulli", "p": 0.1}, "duplicate_p": 0.2},
        "link": [
            {"from": 1, "to": 2, "delay": {"kind": "constant", "value_s": 0.3}},
            {"from": 1, "to": 2, "duplicate_p": 0.0},
            {"from": 2, "to": 3, "loss": {"kind": "none"}, "reorder_p": 0.5},
        ],
    })
    assert network.link[0].sender == 1 and network.link[0].receiver == 2
    s12 = network.link_spec(1, 2)
    assert s12.delay.kind == "constant" and s12.delay.value_s == 0.3
    assert s12.loss.kind == "bernoulli" and s12.loss.p == 0.1
    assert s12.duplicate_p == 0.0  # the later override wins, the earlier one's delay stays
    s23 = network.link_spec(2, 3)
    assert s23.delay.kind == "none" and s23.loss.kind == "none" and s23.reorder_p == 0.5 and s23.duplicate_p == 0.2
    assert network.link_spec(3, 2) == network.default  # directed: 2->3 only
    assert network.link_spec(2, 1) == LinkSpec.model_validate(network.default.model_dump())


def test_link_override_aliases():
    o = LinkOverride.model_validate({"from": 2, "to": 3})
    assert (o.sender, o.receiver) == (2, 3)
    assert o.model_dump(by_alias=True)["from"] == 2


def test_partitions_select_links_by_follower_or_pair():
    s = load_scenario_text(tomli_w.dumps(paper({"partition": [
        {"start_s": 1.0, "end_s": 2.0, "followers": [1]},
        {"start_s": 3.0, "end_s": 4.0, "links": [[2, 3]]},
    ]})), "x")
    windows = {link: build_link_model(s, *link).partitions for link in directed_links(s)}
    assert windows[(1, 2)] == windows[(2, 1)] == windows[(1, 3)] == windows[(3, 1)] == [Window(1.0, 2.0)]
    assert windows[(2, 3)] == [Window(3.0, 4.0)]
    assert windows[(3, 2)] == []


def test_build_link_model_streams_are_per_link_and_seed():
    s = load_scenario_text(tomli_w.dumps(paper({"default": {"delay": {"kind": "uniform", "low_s": 0.0, "high_s": 0.2}}})), "x")
    s2 = load_scenario_text(tomli_w.dumps(paper({"default": {"delay": {"kind": "uniform", "low_s": 0.0, "high_s": 0.2}}},
                                                sim={"seed": 2})), "x")

    def delays(scenario, j, i):
        m = build_link_model(scenario, j, i)
        return [m.imposed_delay_s(0.0, seq) for seq in range(500)]

    assert delays(s, 1, 2) == delays(s, 1, 2)
    assert delays(s, 1, 2) != delays(s, 2, 1)
    assert delays(s, 1, 2) != delays(s2, 1, 2)


BAD_NETWORKS = [
    ({"default": {"delay": {"kind": "constant", "value_s": -0.1}}}, "network.default.delay.constant.value_s"),
    ({"default": {"delay": {"kind": "sinusoid", "c_s": 0.1, "amplitude_s": -0.2, "omega_rad_s": 1.0}}},
     "network.default.delay.sinusoid"),
    ({"default": {"delay": {"kind": "constant", "value_s": float("nan")}}}, "network.default.delay.constant.value_s"),
    ({"default": {"delay": {"kind": "constant", "value_s": float("inf")}}}, "network.default.delay.constant.value_s"),
    ({"link": [{"from": 1, "to": 2, "delay": {"kind": "sinusoid", "c_s": 1.0, "amplitude_s": 0.1,
                                                 "omega_rad_s": float("inf")}}]}, "network.link.0.delay.sinusoid.omega_rad_s"),
    ({"default": {"loss": {"kind": "bernoulli", "p": 1.5}}}, "network.default.loss.bernoulli.p"),
    ({"default": {"loss": {"kind": "bernoulli", "p": -0.01}}}, "network.default.loss.bernoulli.p"),
    ({"default": {"loss": {"kind": "gilbert_elliott", "p_good_to_bad": 0.1, "p_bad_to_good": 2.0}}},
     "network.default.loss.gilbert_elliott.p_bad_to_good"),
    ({"default": {"duplicate_p": 1.2}}, "network.default.duplicate_p"),
    ({"link": [{"from": 1, "to": 2, "duplicate_p": -0.1}]}, "network.link.0.duplicate_p"),
    ({"default": {"delay": {"kind": "gamma", "value_s": 1.0}}}, "network.default.delay"),
    ({"link": [{"from": 1, "to": 7, "loss": {"kind": "bernoulli", "p": 0.1}}]}, "network.link.0"),
    ({"partition": [{"start_s": 5.0, "end_s": 5.0, "followers": [1]}]}, "network.partition.0"),
    ({"partition": [{"start_s": 5.0, "end_s": 4.0, "followers": [1]}]}, "network.partition.0"),
    ({"partition": [{"start_s": 5.0, "end_s": 6.0, "followers": [9]}]}, "network.partition.0"),
    ({"partition": [{"start_s": 5.0, "end_s": 6.0, "links": [[1, 8]]}]}, "network.partition.0"),
    ({"delay_scale": -1.0}, "network.delay_scale"),
]


@pytest.mark.parametrize("network, key", BAD_NETWORKS, ids=[k for _, k in BAD_NETWORKS])
def test_bad_network_sections_name_the_key(tmp_path, network, key):
    message = load_error(write_scenario(tmp_path, paper(network)))
    assert key in message
    assert "s.toml" in message


def test_unknown_follower_message_names_it(tmp_path):
    message = load_error(write_scenario(tmp_path, paper({"link": [{"from": 1, "to": 7}]})))
    assert "follower 7" in message and "network.link.0" in message


def trace_network(rel: str, where: str = "default") -> dict:
    delay = {"kind": "trace", "file": rel}
    if where == "default":
        return {"default": {"delay": delay}}
    return {"link": [{"from": 1, "to": 2, "delay": delay}]}


@pytest.mark.parametrize("where, key", [("default", "network.default.delay.file"), ("link", "network.link.0.delay.file")])
@pytest.mark.parametrize("content, fragment", [
    (None, "cannot read"),
    ("", "no (time, delay) rows"),
    ("0,0.1\n2,0.1\n1,0.2\n", "strictly increasing"),
    ("time_s,delay_s\n0,0.1\n1,abc\n", "expected two numbers"),
    ("0,0.1\n1,-0.5\n", ">= 0"),
], ids=["missing", "empty", "unsorted", "non-numeric", "negative"])
def test_bad_trace_files(tmp_path, where, key, content, fragment):
    files = {} if content is None else {"traces/t.csv": content}
    path = write_scenario(tmp_path / "sc", paper(trace_network("traces/t.csv", where)), files)
    message = load_error(path)
    assert key in message and fragment in message
    assert str(tmp_path / "sc" / "traces" / "t.csv") in message


def test_trace_file_is_read_relative_to_the_scenario(tmp_path, monkeypatch):
    path = write_scenario(tmp_path / "sc", paper(trace_network("traces/t.csv", "link")),
                          {"traces/t.csv": "time_s,delay_s\n# testbed\n0,0.1\n1,0.3\n2,0.2\n"})
    (tmp_path / "elsewhere").mkdir()
    monkeypatch.chdir(tmp_path / "elsewhere")
    s = load_scenario(path)
    spec = s.network.link_spec(1, 2).delay
    assert spec.kind == "trace" and spec.times_s == [0.0, 1.0, 2.0] and spec.delays_s == [0.1, 0.3, 0.2]
    model = build_link_model(s, 1, 2)
    assert isinstance(model.delay, TraceDelay)
    assert model.imposed_delay_s(0.5, 0) == pytest.approx(0.2)
    assert model.imposed_delay_s(9.0, 0) == pytest.approx(0.2)
    assert build_link_model(s, 2, 1).is_ideal
    # the resolved scenario carries the trace inline
    again = load_scenario_text(dump_scenario(s), "dumped")
    assert again.network.link_spec(1, 2).delay.delays_s == [0.1, 0.3, 0.2]


@pytest.mark.parametrize("network, key", [  # (an interpreter each: the second in the slow tier)
    ({"default": {"delay": {"kind": "constant", "value_s": -0.1}}}, "network.default.delay.constant.value_s"),
    pytest.param({"partition": [{"start_s": 5.0, "end_s": 6.0, "followers": [9]}]}, "network.partition.0",
                 marks=pytest.mark.slow),
], ids=["negative-delay", "partition-unknown-follower"])
def test_sff_run_bad_network_exits_2(tmp_path, network, key):
    path = write_scenario(tmp_path, paper(network))
    out = tmp_path / "x"
    proc = subprocess.run([sys.executable, "-m", "sff.scenarios.cli", "run", str(path), "--out", str(out)],
                          capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert key in proc.stderr and "sff: error:" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert not out.exists()


# --------------------------------------------------------------------------------------------
# 7. start-up warnings


NU_AS_PRINTED = "nu = 1.111 (controller.nu; the paper prints nu = p/q) is not in (0, 1)"


@pytest.mark.parametrize("name", ["paper", "paper-delay", "paper-learning"])
def test_presets_warn_only_that_nu_as_printed_is_not_finite_time(name):
    (warning,) = scenario_warnings(load_scenario(name))
    assert warning.startswith(NU_AS_PRINTED)
    assert scenario_warnings(load_scenario(name, ["controller.nu=0.5"])) == []


def test_theorem_3_takes_rho_ij_equal_to_rho_ji():
    """A fast delay on 1->2 only: follower 1's own incoming links are slow, but rho_12 = rho_21
    must also satisfy rho_21 (1 - h_21)... so follower 1's (45) fails too."""
    fast = {"from": 1, "to": 2, "delay": {"kind": "sinusoid", "c_s": 1.0, "amplitude_s": -0.9, "omega_rad_s": 1.0}}
    s = load_scenario("paper-delay")
    data = s.model_dump(mode="json", exclude_none=True, by_alias=True)
    data["network"]["link"] = [fast if (link["from"], link["to"]) == (1, 2) else link for link in data["network"]["link"]]
    theorem = [w for w in scenario_warnings(load_scenario_text(tomli_w.dumps(data), "x")) if w.startswith("Theorem 3")]
    assert any(w.startswith("Theorem 3, follower 1:") for w in theorem), theorem
    assert any(w.startswith("Theorem 3, follower 2:") for w in theorem), theorem
    assert not any(w.startswith("Theorem 3, follower 3:") for w in theorem), theorem


@pytest.mark.parametrize("network, says", [
    ({"default": {"loss": {"kind": "bernoulli", "p": 0.05}}}, "random loss: a held value ages at rate 1"),
    ({"partition": [{"start_s": 1.0, "end_s": 2.5, "links": [[1, 2]]}]}, "ages at rate 1 for up to 1.5 s"),
])
def test_remark_3_counts_loss_and_partitions(network, says):
    s = load_scenario_text(tomli_w.dumps(paper(network, controller={"law": "nftsm-cnn-delay"})), "x")
    remark = [w for w in scenario_warnings(s) if w.startswith("Remark 3")]
    assert remark and all(says in w for w in remark), remark
    assert any("cannot hold with h_ij >= 1" in w for w in scenario_warnings(s))


def test_kappa2_below_the_switch_threshold_warns():
    warnings = scenario_warnings(load_scenario("paper", ["controller.kappa2=0.2"]))
    assert any(w.startswith("kappa2 = 0.2 < F_iM = 2") for w in warnings), warnings


def test_a_disconnected_graph_warns():
    adjacency = [[0.0, 1.1, 0.0], [1.1, 0.0, 0.0], [0.0, 0.0, 0.0]]
    warnings = scenario_warnings(load_scenario("paper", [f"graph.adjacency={adjacency}"]))
    assert any("not connected" in w for w in warnings), warnings
    assert not any("not connected" in w for w in scenario_warnings(load_scenario("paper")))


def test_remark_3_warning_when_the_delay_changes_too_fast():
    s = load_scenario("paper-delay", ["network.delay_scale=30"])
    remark = [w for w in scenario_warnings(s) if w.startswith("Remark 3")]
    # |A w| * 30 = 1.2 on 1<->2, 0.6 on 1<->3, 0.9 on 2<->3
    assert len(remark) == 2
    assert any("1->2" in w for w in remark) and any("2->1" in w for w in remark)
    assert not any("1->3" in w or "2->3" in w for w in remark)
    theorem = [w for w in scenario_warnings(s) if w.startswith("Theorem 3")]
    assert any("follower 1" in w and "cannot hold" in w for w in theorem)
    assert any("follower 2" in w and "cannot hold" in w for w in theorem)


def test_remark_3_just_below_one_is_silent():
    s = load_scenario("paper-delay", ["network.delay_scale=24"])  # 0.04 * 24 = 0.96
    assert not [w for w in scenario_warnings(s) if w.startswith("Remark 3")]


@pytest.mark.parametrize("default", [{"delay": {"kind": "uniform", "low_s": 0.0, "high_s": 0.1}},
                                     {"reorder_p": 0.1}])
def test_jitter_and_reordering_have_no_rate_bound(default):
    s = load_scenario_text(tomli_w.dumps(paper({"default": default}, controller={"law": "nftsm-cnn-delay"})), "x")
    assert delay_rate_bound(s, 1, 2) == math.inf
    assert len([w for w in scenario_warnings(s) if w.startswith("Remark 3")]) == 6


def test_theorem_3_warning_with_rho_zero():
    s = load_scenario("paper-delay", ["controller.rho=0.0", "network.delay_scale=20"])
    warnings = scenario_warnings(s)
    assert not [w for w in warnings if w.startswith("Remark 3")]
    theorem = [w for w in warnings if w.startswith("Theorem 3")]
    assert len(theorem) == 3
    for i in (1, 2, 3):
        assert any(f"follower {i}:" in w and "controller.rho" in w for w in theorem)
    # with rho = 1 and a milder scale (h <= 0.2), sum_j 1.1 / (1 - h_ij) <= 2.6 < 2 + 2.2: no warning
    assert not [w for w in scenario_warnings(load_scenario("paper-delay", ["network.delay_scale=5"]))
                if w.startswith("Theorem 3")]


@pytest.mark.parametrize("network", [
    {"default": {"delay": {"kind": "constant", "value_s": 0.1}}},
    {"default": {"loss": {"kind": "bernoulli", "p": 0.1}}},
    {"partition": [{"start_s": 1.0, "end_s": 2.0, "links": [[1, 2]]}]},
])
def test_law_14_with_impaired_links_warns(network):
    s = load_scenario_text(tomli_w.dumps(paper(network)), "x")
    law = [w for w in scenario_warnings(s) if w.startswith("law (14)")]
    assert len(law) == 1
    expected = 1 if "partition" in network else 6
    assert f"{expected} link(s)" in law[0]


def test_law_14_with_the_paper_delays_warns():
    s = load_scenario("paper-delay", ["controller.law=nftsm-cnn"])
    assert any(w.startswith("law (14)") and "6 link(s)" in w for w in scenario_warnings(s))


# --------------------------------------------------------------------------------------------
# 8. the in-process reference simulation


def test_zero_delay_links_reproduce_the_ideal_run_exactly():
    ideal = load_scenario("paper")
    zero = load_scenario("paper", ['network.default.delay={kind="constant",value_s=0.0}'])
    assert zero.network.default.delay.kind == "constant"
    links_ideal, links_zero = [], []
    a = simulate(ideal, steps=300, links_out=links_ideal)
    b = simulate(zero, steps=300, links_out=links_zero)
    assert all(rx.ideal for rx in links_ideal) and all(rx.ideal for rx in links_zero)
    assert set(a) == set(b)
    for name in a:
        assert np.array_equal(a[name], b[name]), name
    for rx in links_zero:
        r = rx.report()
        assert np.array_equal(r["delivered_step"], r["delivered_send_step"])
        assert np.array_equal(r["delivered_send_step"], np.arange(300))


def receive_oracle(delay_of, steps: int, dt: float = DT) -> list[int]:
    """The paper's s_j(t - T_ij(t)), independently: at step k the newest send step m with
    t_m <= t_k - T(t_k) (up to a femtosecond), else -1."""
    out = []
    for k in range(steps):
        cutoff = k * dt - delay_of(k * dt)
        newest = -1
        for m in range(k, -1, -1):
            if m * dt <= cutoff + 1e-12:
                newest = m
                break
        out.append(newest)
    return out


def test_paper_delay_links_follow_the_sinusoids_of_the_receivers_time():
    s = load_scenario("paper-delay")
    assert s.network.delay_reference == "receive"
    steps = 400
    links: list[LinkReceiver] = []
    out = simulate(s, steps=steps, links_out=links)
    assert out["q"].shape == (steps, 3, 3) and np.all(np.isfinite(out["q"]))
    assert sorted((rx.model.sender, rx.model.receiver) for rx in links) == sorted(PAPER_DELAYS)
    dt = s.sim.dt_s
    for rx in links:
        c, a, w = PAPER_DELAYS[(rx.model.sender, rx.model.receiver)]
        r = rx.report()
        send, delivered = r["delivered_send_step"], r["delivered_step"]
        # each message is taken at the first step t with t - T(t) >= its send time, T(t) recorded
        truth = c + a * np.sin(w * delivered * dt)
        assert np.allclose(r["imposed_delay_s"][send], truth, atol=1e-12)
        assert np.all(delivered * dt - truth >= send * dt - 1e-9)
        before = delivered - 1
        assert np.all(before * dt - (c + a * np.sin(w * before * dt)) < send * dt + 1e-9)
        assert send.tolist() == sorted(send.tolist()) and rx.out_of_order == 0 and rx.duplicates_discarded == 0
        newest = receive_oracle(lambda t, c=c, a=a, w=w: c + a * math.sin(w * t), steps, dt)[-1]
        assert rx.value_send_step == newest


@pytest.mark.parametrize("delay", [
    SinusoidDelay(1.0, -0.3, 0.1),  # (51), T' <= 0.03
    SinusoidDelay(0.3, -0.2, 0.5, 0.0),
    SinusoidDelay(0.05, 0.045, 3.0, 1.0),
    ConstantDelay(0.037),
    TraceDelay(np.array([0.0, 1.0, 2.0, 4.0]), np.array([0.05, 0.4, 0.1, 0.3])),  # T' up to 0.35
], ids=["paper-51", "sinusoid-slow", "sinusoid-fast", "constant", "trace"])
def test_receive_convention_uses_the_newest_message_sent_by_t_minus_T_of_t(delay):
    steps = 600
    rx, in_use, in_use_step = drive(link(delay, reference="receive"), steps)
    expected = receive_oracle(lambda t: delay.delay_s(t, 0), steps)
    assert in_use_step == expected
    assert in_use == expected_values(expected)


@pytest.mark.parametrize("delay", [
    lambda: SinusoidDelay(1.0, -0.3, 0.1),
    lambda: JitterDelay("uniform", 0.0, 0.5, DrawStream(7, 1, 2, net.DELAY)),
    lambda: TraceDelay(np.array([0.0, 1.0, 2.0, 4.0]), np.array([0.05, 0.4, 0.1, 0.3]), "loop"),
], ids=["paper-51", "jitter", "trace"])
def test_receive_convention_remembers_each_steps_delay_without_changing_a_delivery(delay):
    """A link keeps T_ij(t_k) of the steps its searches looked at (``LinkModel._lags``): every
    message's (delivery step, delay) equals that of a link that never saw another message - in
    order, out of order, after a jump far ahead, and with a reordering extra."""
    def model(reorder_p=0.0):
        return link(delay(), reference="receive", reorder_p=reorder_p, reorder_extra_s=0.07)

    sends = [*range(0, 800), 700, 30, 799, *range(5000, 5040), 2, 4000, 10**5, *range(4000, 4100)]
    for reorder_p in (0.0, 0.3):
        kept = model(reorder_p)
        for seq, send in enumerate(sends):
            assert repr(kept.delivery(send, seq, DT)) == repr(model(reorder_p).delivery(send, seq, DT)), (send, seq)


def test_remembered_delays_keep_the_sign_of_a_zero_delay():
    """A reordered message's delay is its own sum: with an extra of -0.0 on a delay of -0.0 it is
    -0.0, and the unreordered message of the same step still gets 0.0, as without the memo."""
    class Draws:  # message 0 reordered, message 1 not
        def __getitem__(self, seq: int) -> float:
            return 0.0 if seq == 0 else 0.99

    def model():
        return LinkModel(1, 2, ConstantDelay(0.02), NoLoss(), reorder_p=0.5, reorder_extra_s=-0.0, delay_scale=-0.0,
                         reference="receive", reorder_draws=Draws())

    kept = model()
    for seq in (0, 1, 0, 1):
        assert repr(kept.delivery(5, seq, DT)) == repr(model().delivery(5, seq, DT))
    assert repr(kept.delivery(5, 1, DT)) == "(5, 0.0)"


def test_remembered_delays_stay_bounded_in_any_order_of_send_steps(monkeypatch):
    """What a link keeps stays within its bounds and its scans stay few: after a message from far
    ahead, with send steps falling by more than the pruning step each message (until the memo
    starts again), and through a search that never ends (a delay growing as fast as time)."""
    kept = link(SinusoidDelay(1.0, -0.3, 0.1), reference="receive")
    for seq, send in enumerate([*range(0, 1000), 10**5, *range(1000, 4000)]):
        kept.delivery(send, seq, DT)
        assert len(kept._lags[DT]) <= 2 * net.LAG_PRUNE_STEPS + 300
    falling = link(SinusoidDelay(1.0, -0.3, 0.1), reference="receive")
    sizes = []
    for seq in range(25_000):
        falling.delivery(10**8 - 600 * seq, seq, DT)
        sizes.append(len(falling._lags[DT]))
    assert max(sizes) <= net.LAG_KEEP_STEPS + net.LAG_PRUNE_STEPS
    assert min(sizes[20_000:]) < net.LAG_PRUNE_STEPS  # it started again

    class Growing(net.DelayModel):  # T(t) = 2 t: a message is never visible
        def delay_s(self, time_s: float, seq: int) -> float:
            return 2.0 * time_s

    monkeypatch.setattr(net, "MAX_RECEIVE_SEARCH_STEPS", 20_000)
    never = link(Growing(), reference="receive")
    assert never.delivery(100, 0, DT)[0] == net.NEVER
    assert len(never._lags[DT]) <= net.LAG_PRUNE_STEPS


def test_the_two_conventions_differ_by_the_delays_change_over_one_delay():
    """For (51) t - T(t) and tau + T(tau) differ by about T T' <= 1.3 * 0.03 s: a few steps."""
    delay = SinusoidDelay(1.0, -0.3, 0.1)
    steps = 3000
    _, _, receive = drive(link(delay, reference="receive"), steps)
    _, _, send = drive(link(delay, reference="send"), steps)
    gap = np.abs(np.array(receive) - np.array(send))
    assert gap.max() <= math.ceil(1.3 * 0.03 / DT) + 1
    assert gap.max() >= 1  # they are not the same convention


def test_receive_convention_jitter_is_drawn_per_receiving_step_and_deterministic():
    def jitter():
        return JitterDelay("uniform", 0.0, 0.1, DrawStream(7, 1, 2, net.DELAY))

    a = drive(link(jitter(), reference="receive"), 500)
    b = drive(link(jitter(), reference="receive"), 500)
    assert a[2] == b[2] and a[0].report()["imposed_delay_s"].tolist() == b[0].report()["imposed_delay_s"].tolist()
    r = a[0].report()
    draws = jitter()
    for send, step in zip(r["delivered_send_step"], r["delivered_step"]):
        assert step * DT - draws.delay_s(step * DT, int(step)) >= send * DT - 1e-9  # T of the receiver's step



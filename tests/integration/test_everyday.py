"""Issue 17: everyday use without surprises - each case a user met in the first week."""

from __future__ import annotations

import os
import socket
import subprocess

import pytest

from sff.scenarios.launch.launcher import CLAIM_FILE, claim_run_dir, free_port
from sff.scenarios.spec.loader import ScenarioError
from tests.helpers import SFF, sff, stop_children, summary_of


def one_line(result: subprocess.CompletedProcess) -> str:
    """The error a command printed: exactly one line besides the scenario's warnings, no traceback."""
    lines = [line for line in result.stderr.splitlines() if line.strip() and not line.startswith("sff: warning")]
    assert "Traceback" not in result.stderr and len(lines) == 1, result.stderr
    return lines[0]


def test_a_run_directory_is_claimed_once(tmp_path):
    claim_run_dir(tmp_path / "run", "name = 'x'\n")
    assert (tmp_path / "run" / CLAIM_FILE).read_text().strip().isdigit()
    with pytest.raises(ScenarioError, match="already holds a run"):
        claim_run_dir(tmp_path / "run", "name = 'x'\n")


def test_two_runs_into_one_out_at_once_one_gets_it_and_the_other_exits_2_naming_it(tmp_path):
    """Both claimed it (check, then mkdir(exist_ok=True)): one plant died with a BlockingIOError
    traceback, the logs interleaved, the last summary.json won."""
    out = tmp_path / "shared"
    runs = [subprocess.Popen([*SFF, "run", "--out", str(out), "--quiet", "--no-figures", "--set", "sim.duration_s=1"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    finished = [(*p.communicate(timeout=120), p.returncode) for p in runs]
    assert sorted(code for _, _, code in finished) == [0, 2], finished
    (_, refused, _), = [f for f in finished if f[2] == 2]
    assert "already holds a run (or another run is starting there)" in refused and str(out) in refused
    errors = [line for line in refused.splitlines() if line.strip() and not line.startswith("sff: warning")]
    assert "Traceback" not in refused and len(errors) == 1, refused
    assert summary_of(out)["status"] == "completed" and len(list((out / "logs").glob("plant*.log"))) == 1


@pytest.mark.parametrize("command", [
    ["run", "--zenoh-config", "{fifo}"],
    ["plant", "paper", "--run-id", "x", "--run-key-file", "{fifo}"],
    ["agent", "--id", "1", "--run-id", "x", "--connect", "tcp/127.0.0.1:9", "--zenoh-config", "{fifo}"],
    ["agent", "--id", "1", "--run-id", "x", "--connect", "tcp/127.0.0.1:9", "--run-key-file", "{fifo}"],
], ids=["run-zenoh-config", "plant-key", "agent-zenoh-config", "agent-key"])
def test_a_fifo_where_a_file_is_expected_is_refused_not_read(tmp_path, command):
    """--zenoh-config or --run-key-file naming a FIFO hung (the first ignored SIGTERM)."""
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    args = [a.format(fifo=fifo) for a in command] + (["--out", str(tmp_path / "out")] if command[0] != "agent" else [])
    result = sff(*args, timeout=30)
    assert result.returncode == 2 and "not a regular file" in one_line(result)


def test_an_unusable_listen_endpoint_is_refused_before_anything_starts(tmp_path):
    """`sff run --listen bogus` and a port in use ended in a RuntimeError traceback, exit 1."""
    bogus = sff("run", "--listen", "bogus", "--out", str(tmp_path / "a"), "--quiet")
    assert bogus.returncode == 2 and one_line(bogus).startswith("sff: error: --listen bogus: bad endpoint")
    port = free_port()
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", port))
        taken.listen()
        busy = sff("run", "--listen", f"tcp/127.0.0.1:{port}", "--out", str(tmp_path / "b"), "--quiet")
    assert busy.returncode == 2 and "cannot listen there (Address already in use)" in one_line(busy)
    assert not (tmp_path / "b" / "results.h5").exists()


def test_plot_and_compare_of_a_truncated_run_say_so_in_one_line(tmp_path):
    good = tmp_path / "good"
    assert sff("run", "--out", str(good), "--set", "sim.duration_s=0.5", "--quiet", "--no-figures").returncode == 0
    cut = tmp_path / "cut"
    cut.mkdir()
    data = (good / "results.h5").read_bytes()
    (cut / "results.h5").write_bytes(data[: len(data) // 2])
    for result in (sff("plot", str(cut)), sff("compare", str(good), str(cut))):
        assert result.returncode == 1 and f"{cut}/results.h5: cannot be read as HDF5 (truncated at byte" in one_line(result)


@pytest.mark.parametrize("sets, code", [([], 141),
                                        (["safety.keep_out_m=1000", 'safety.on_violation="degrade"'], 1)])
def test_a_reader_that_leaves_early_cuts_the_output_not_the_run(tmp_path, sets, code):
    """`sff run ... | head -1`: the reader has gone when the result line is printed (stdout buffered,
    as in a shell). The run's results are whole; a clean run ends as if by SIGPIPE (141), a degraded
    one still with 1 and its reason on stderr; no traceback."""
    out = tmp_path / "run"
    reader, writer = os.pipe()
    os.close(reader)  # nobody will read what it prints
    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}
    try:
        result = subprocess.run([*SFF, "run", "--out", str(out), "--set", "sim.duration_s=0.2", "--no-figures",
                                 *[a for s in sets for a in ("--set", s)]],
                                stdout=writer, stderr=subprocess.PIPE, text=True, timeout=120, env=env)
    finally:
        os.close(writer)
    assert result.returncode == code and "Traceback" not in result.stderr, result.stderr
    assert summary_of(out)["status"] == ("completed" if code == 141 else "degraded")
    if code == 1:
        assert "sff: keep-out violated" in result.stderr


def test_a_mistyped_flag_shows_the_subcommands_usage(tmp_path):
    result = sff("run", "--bogus", "--out", str(tmp_path / "x"))
    assert result.returncode == 2 and result.stderr.startswith("usage: sff run ") and "unrecognized arguments: --bogus" \
        in result.stderr


def test_an_agent_with_another_key_than_the_plant_is_told_in_seconds_not_at_the_start_up_timeout(tmp_path):
    """It was told only after the whole start-up timeout (60 s by default)."""
    from sff.bus.auth import RunKey
    from tests.helpers import stop_children

    keys = [tmp_path / "plant.key", tmp_path / "agent.key"]
    for key in keys:
        RunKey.generate().write(key)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    plant = subprocess.Popen([*SFF, "plant", "paper", "--run-id", "keys", "--listen", endpoint, "--out",
                              str(tmp_path / "plant"), "--run-key-file", str(keys[0]), "--set", "sim.startup_timeout_s=30"],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        agent = sff("agent", "--id", "1", "--run-id", "keys", "--connect", endpoint, "--mode", "client",
                    "--run-key-file", str(keys[1]), timeout=25)
    finally:
        stop_children([plant])
    assert agent.returncode == 2 and "signs with another run key than this agent's" in agent.stderr, agent.stderr


def test_a_plant_that_fails_inside_the_run_names_the_failure_in_summary_json_and_the_cli_line(tmp_path):
    """Issue 25: an exception no check foresaw (a control period of 1e300 s crashed in numba) left
    summary.json's error null and the CLI saying "the run failed". Here the plant's results.h5 is
    a link to a volume that is not there: the plant cannot create it once the agents are live."""
    out = tmp_path / "run"
    out.mkdir()
    (out / "results.h5").symlink_to(tmp_path / "unmounted" / "results.h5")
    result = sff("run", "--out", str(out), "--set", "sim.duration_s=0.05", "--quiet", "--no-figures")
    summary = summary_of(out)
    assert result.returncode == 1 and summary["status"] == "failed", result.stderr
    assert summary["error"].startswith("the plant failed at step 0: FileNotFoundError: ") and \
        str(out / "results.h5") in summary["error"], summary["error"]
    assert f"sff: {summary['error']}" in result.stderr.splitlines(), result.stderr
    assert "Traceback" in (out / "logs" / "plant.log").read_text()  # the whole of it, for whoever reads the log


def test_a_hand_started_plant_ends_with_the_result_line_and_shows_a_person_no_marker(tmp_path):
    """It printed SFF-PLANT-LISTENING and INFO lines but no result and no figures (issue 26)."""
    import pty

    from sff.bus.process import READY_LINE

    endpoint, out = f"tcp/127.0.0.1:{free_port()}", tmp_path / "by-hand"
    terminal, plant_end = pty.openpty()  # the plant's stdout is a person's terminal
    plant = subprocess.Popen([*SFF, "plant", "paper", "--run-id", "by-hand", "--listen", endpoint, "--out", str(out),
                              "--set", "sim.duration_s=1"], stdout=plant_end, stderr=subprocess.DEVNULL,
                             start_new_session=True)
    os.close(plant_end)
    agents = [subprocess.Popen([*SFF, "agent", "--id", str(i), "--run-id", "by-hand", "--mode", "client", "--connect",
                                endpoint], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
              for i in (1, 2, 3)]
    try:
        assert plant.wait(timeout=120) == 0
        shown = b""
        while True:
            try:
                chunk = os.read(terminal, 65536)
            except OSError:  # the plant has closed its end
                break
            if not chunk:
                break
            shown += chunk
    finally:
        stop_children([plant, *agents])
        os.close(terminal)
    text = shown.decode()
    assert READY_LINE not in text
    assert "completed: 100 steps, 1.00 s simulated" in text and f"figures: sff plot {out}" in text, text


def test_ctrl_c_while_sff_plot_draws_ends_with_a_line_and_whole_figures(tmp_path):
    """A Ctrl-C while a 1,000-follower run's figures were drawn printed a 30-line matplotlib
    traceback: now one line naming `sff plot DIR`, exit 130, and only whole PNGs."""
    import signal
    import time

    from tests.helpers import wait_for
    from tests.unit.test_figures import PNG_SIGNATURE, write_results

    write_results(tmp_path)
    started = time.time()
    plot = subprocess.Popen([*SFF, "plot", str(tmp_path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_for(lambda: any(p.stat().st_mtime >= started for p in (tmp_path / "figures").glob("*.png")), 60.0,
                 "the first figure")
        plot.send_signal(signal.SIGINT)
        _, err = plot.communicate(timeout=60)
    finally:
        stop_children([plot])
    assert plot.returncode == 130, err
    assert "Traceback" not in err and err.strip().splitlines() == [
        f"sff: interrupted; the figures drawn so far are whole, sff plot {tmp_path} draws them all"]
    left = list((tmp_path / "figures").iterdir())
    assert all(p.suffix in (".png", ".json") for p in left)  # no partial file left behind
    assert all(p.read_bytes()[:8] == PNG_SIGNATURE for p in left if p.suffix == ".png")

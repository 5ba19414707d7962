"""What `sff watch` shows of a run's Progress: in a keyed run only what its plant signed."""

from __future__ import annotations

from sff.bus.auth import RunKey, new_nonce
from sff.bus.messages import Progress
from sff.scenarios.ops.watch import RunView

KEY = "sff/r/progress"
GENUINE, FORGED = Progress(10, 100, 0.1).encode(), Progress(99999, 100000, 999.9).encode()


def _shown(run: RunView, payload: bytes, mac: bytes | None) -> int | None:
    run.take(KEY, payload, mac, lambda: None)
    return run.progress.step if run.progress is not None else None


def test_with_the_key_only_the_plants_signature_passes():
    key = RunKey.generate().bound(new_nonce())
    run = RunView("r", keyed=True, run_key=key)
    assert _shown(run, FORGED, None) is None and _shown(run, FORGED, bytes(16)) is None
    assert _shown(run, GENUINE, key.sign(KEY, GENUINE)) == 10
    assert _shown(run, FORGED, key.bound(new_nonce()).sign(KEY, FORGED)) == 10  # another run instance's MAC
    assert run.forged == 3


def test_without_the_key_a_keyed_runs_progress_without_a_mac_is_not_shown():
    run = RunView("r", keyed=True)
    assert _shown(run, FORGED, None) is None and run.forged == 1
    assert _shown(run, GENUINE, bytes(16)) == 10  # a MAC it cannot check: shown (the run says it is unchecked)


def test_progress_waits_for_the_scenario_and_an_unkeyed_runs_is_shown():
    run = RunView("r")
    assert _shown(run, FORGED, None) is None and run.waiting is not None and run.forged == 0
    run.keyed = False
    assert _shown(run, GENUINE, None) == 10

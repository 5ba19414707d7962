"""Issue 26: one installed copy. The launcher's children run the sff the launcher runs - not the
checkout in the working directory, which would shadow an installed copy (numba compiled both, and
the README's first perturbed run timed out doing so) - and the repository's folders are not
packages of their own."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_every_process_of_a_run_imports_the_launchers_copy_of_sff(tmp_path):
    """From the checkout, the installed command and every process it starts name one copy."""
    sff_command = Path(sys.executable).with_name("sff")
    launcher_copy = subprocess.run([sys.executable, "-P", "-c", "import sff; print(sff.__path__[0])"], cwd=tmp_path,
                                   capture_output=True, text=True, check=True).stdout.strip()
    out = tmp_path / "run"
    result = subprocess.run([str(sff_command), "run", "--set", "sim.duration_s=0.5", "--no-figures", "--quiet",
                             "--out", str(out)], cwd=ROOT, capture_output=True, text=True, timeout=240,
                            env={**os.environ, "SFF_LOG_LEVEL": "DEBUG"})  # each process names its copy at DEBUG
    assert result.returncode == 0, result.stderr
    copies = {log.name: re.findall(r"sff imported from (\S+)", log.read_text()) for log in (out / "logs").glob("*.log")}
    assert set(copies) == {"plant.log", "agent-1.log", "agent-2.log", "agent-3.log"}
    assert all(found == [launcher_copy] for found in copies.values()), (launcher_copy, copies)


def test_the_repositorys_folders_are_not_top_level_packages():
    for name in ("bus", "plant", "agents", "scenarios"):
        result = subprocess.run([sys.executable, "-c", f"import {name}"], cwd=ROOT, capture_output=True, text=True)
        assert result.returncode == 1 and f"its {name}/ is sff.{name} (import sff)" in result.stderr, result.stderr
    result = subprocess.run([sys.executable, "-c", "import sff; print(sff.run.__module__, sff.__version__)"], cwd=ROOT,
                            capture_output=True, text=True)
    assert result.returncode == 0 and result.stdout.split()[0] == "sff.scenarios.api", result.stderr

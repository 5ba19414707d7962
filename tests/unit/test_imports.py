"""The import rule: imports point one way, and an agent process carries nothing it does not use.

    bus/                transport and network emulation; imports nothing of plant/, agents/, scenarios/
    plant/desired.py    a leaf: imports nothing of the project (the agents and the plant share it)
    agents/             may import bus/ and plant.desired, never the rest of plant/ or scenarios/
    plant/              may import bus/ only (its settings are plain data: plant.settings), never agents/
                        or scenarios/
    numeric cores       (everything but the *process.py adapters) import neither zenoh nor msgpack
"""

from __future__ import annotations

import ast
import base64
import pickle
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("bus", "plant", "agents", "scenarios")
ADAPTERS = {"bus/session.py", "bus/inbox.py", "bus/ping.py", "bus/query.py", "bus/wiring.py", "bus/messages.py",
            "bus/process.py", "agents/handshake.py", "agents/process.py", "plant/process.py"}


def imports_of(path: Path) -> set[str]:
    """Every module a file imports, at any depth (lazy imports inside functions count too)."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def ours(names: set[str]) -> set[str]:
    """The project's modules among these names, as their package-relative names (sff.bus.keys -> bus.keys)."""
    return {n.removeprefix("sff.") for n in names if n.startswith("sff.") and n.split(".")[1] in PACKAGES}


def files(package: str) -> list[Path]:
    return sorted((ROOT / package).glob("*.py"))


@pytest.mark.parametrize("path", files("bus"), ids=lambda p: p.name)
def test_bus_imports_no_role(path):
    bad = {n for n in ours(imports_of(path)) if not n.startswith("bus")}
    assert not bad, f"{path.name} imports {bad}"


def test_desired_motion_is_a_leaf():
    assert not ours(imports_of(ROOT / "plant" / "desired.py"))
    assert imports_of(ROOT / "plant" / "desired.py") <= {"__future__", "math", "dataclasses"}


@pytest.mark.parametrize("path", files("agents"), ids=lambda p: p.name)
def test_agents_import_only_the_bus_and_the_desired_motion(path):
    bad = {n for n in ours(imports_of(path)) if not (n.startswith(("agents", "bus")) or n == "plant.desired")}
    assert not bad, f"{path.name} imports {bad}"


@pytest.mark.parametrize("path", files("plant"), ids=lambda p: p.name)
def test_plant_imports_only_the_bus(path):
    bad = {n for n in ours(imports_of(path)) if not n.startswith(("plant", "bus"))}
    assert not bad, f"{path.name} imports {bad}"


CORES = [p for pkg in ("bus", "plant", "agents") for p in files(pkg) if f"{pkg}/{p.name}" not in ADAPTERS]


@pytest.mark.parametrize("path", CORES, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_numeric_cores_import_neither_zenoh_nor_msgpack(path):
    assert not {n.split(".")[0] for n in imports_of(path)} & {"zenoh", "msgpack"}


def test_an_agent_process_loads_no_heavy_library():
    """What `sff agent` loads before it opens its session: no numpy, numba, pydantic, scipy,
    h5py, matplotlib, nor OpenSSL's libcrypto through hashlib (3.6 MB each; a 100-follower swarm is
    100 of these processes)."""
    code = ("import sys, sff.scenarios.cli as c; c.build_parser(); import sff.agents.process, sff.agents.config, "
            "sff.agents.core; "
            "print(sorted(m for m in ('numpy', 'numba', 'pydantic', 'scipy', 'h5py', 'matplotlib', 'tqdm', '_hashlib') "
            "if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True)
    assert out.stdout.strip() == "[]"


EVERY_MODULE = [p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))]


@pytest.mark.parametrize("path", EVERY_MODULE, ids=lambda p: str(p.relative_to(ROOT)))
def test_no_module_imports_another_modules_private_names(path):
    """A name with a leading underscore is its module's own (plant/stepper.py took four kernels that way)."""
    private = {f"{node.module}.{alias.name}" for node in ast.walk(ast.parse(path.read_text()))
               if isinstance(node, ast.ImportFrom) and node.module and node.level == 0 and ours({node.module})
               for alias in node.names if alias.name.startswith("_")}
    assert not private, f"{path.relative_to(ROOT)} imports {private}"


def test_the_exit_codes_are_defined_once():
    """Every process and command takes its exit codes from bus.process (there were two definitions)."""
    defining = set()
    for path in EVERY_MODULE:
        for node in ast.parse(path.read_text()).body:
            targets = node.targets if isinstance(node, ast.Assign) else [node.target] if isinstance(node, ast.AnnAssign) else []
            names = {n.id for t in targets for n in ast.walk(t) if isinstance(n, ast.Name)}
            if any(name.startswith("EXIT_") for name in names):
                defining.add(str(path.relative_to(ROOT)))
    assert defining == {"bus/process.py"}


def loaded_after(code: str, modules: tuple[str, ...]) -> list[str]:
    """Which of ``modules`` a fresh interpreter holds after running ``code``."""
    probe = f"import sys\n{code}\nprint(sorted(m for m in {modules!r} if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, cwd=ROOT, check=True)
    return ast.literal_eval(out.stdout.strip())


def test_sff_run_starts_its_plant_without_the_plants_libraries():
    """What `sff run` does before it starts the plant (load and check the scenario, claim the run
    directory) loads neither numba nor h5py, scipy, matplotlib: each would delay the plant's start."""
    code = ("import sff.scenarios.cli as c; c.build_parser()\n"
            "from sff.scenarios.launch.launcher import Launcher, check_laws, dump_scenario, run_scenario\n"
            "from sff.scenarios.spec.checks import scenario_warnings\n"
            "from sff.scenarios.spec.loader import load_scenario\n"
            "s = load_scenario('paper'); check_laws(s); scenario_warnings(s); dump_scenario(s)")
    assert loaded_after(code, ("numba", "h5py", "scipy", "matplotlib", "pandas", "xarray")) == []


def test_the_plant_listens_before_it_loads_numba():
    """A plant process builds itself and opens its session with no compiled kernel loaded: numba and
    h5py come after (PlantProcess.load_numeric_core), while the agents connect."""
    code = ("import sff.scenarios.cli as c; c.build_parser()\n"
            "from sff.plant.process import PlantProcess\n"
            "from sff.scenarios.launch.launcher import claim_run_dir\n"
            "from sff.scenarios.spec.loader import dump_scenario, load_scenario\n"
            "from sff.scenarios.spec.model import plant_settings\n"
            "s = load_scenario('paper'); PlantProcess(plant_settings(s), dump_scenario(s), 'unused', 'r', listen=[])")
    assert loaded_after(code, ("numba", "h5py", "scipy", "matplotlib", "pandas", "xarray")) == []


def test_sff_run_starts_its_early_plant_before_any_heavy_import():
    """``sff run`` starts the plant's process first (scenarios.launch.early), so that its imports run
    beside the launcher's: the CLI and the early plant's handle load none of them."""
    code = ("import sff.scenarios.cli as c; c.build_parser()\n"
            "from sff.scenarios.launch.early import EarlyPlant\n"
            "from sff.scenarios.launch.zygote import ZYGOTE_ENV")
    assert loaded_after(code, ("numpy", "pydantic", "zenoh", "msgpack", "numba", "h5py", "scipy")) == []


def test_an_early_plant_builds_its_run_without_the_scenario_models_or_numbas_compiler():
    """What ``sff run`` hands the plant it started early (``cli.plant_inputs``, pickled:
    scenarios.launch.early) builds the plant and loads its compiled step from numba's cache with
    neither pydantic nor numba's compiler registries loaded (``plant.stepper.load_cached_code_lightly``:
    0.4-0.5 s of the plant's CPU before step 0); a kernel that is not in the cache still compiles,
    and that loads them."""
    from sff.scenarios.cli import parse, plant_inputs

    inputs = base64.b64encode(pickle.dumps(plant_inputs(parse(["plant", "paper", "--run-id", "r"])))).decode()
    registries = ("pydantic", "numba.np.arraymath", "scipy.linalg")
    probe = (f"import base64, pickle, sys\n"
             f"import sff.plant.process, sff.scenarios.cli\n"
             f"from sff.plant.process import PlantProcess\n"
             f"from sff.plant.stepper import numeric_core_is_cached\n"
             f"from sff.scenarios.launch.zygote import load_compiled_step\n"
             f"inputs = pickle.loads(base64.b64decode({inputs!r}))\n"
             f"PlantProcess(inputs.settings, inputs.text, 'unused', 'r', listen=[], warnings=inputs.warnings)\n"
             f"assert numeric_core_is_cached(inputs.settings.inertial)\n"
             f"load_compiled_step(inputs.settings)\n"
             f"import sff.plant.stepper as s\n"
             f"print(len(s._plant_step.overloads), sorted(m for m in {registries!r} if m in sys.modules))\n"
             f"from numba import njit\n"
             f"print(njit(lambda x: x * 2.0)(1.5), 'numba.np.arraymath' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    loaded, compiled = out.stdout.splitlines()
    assert loaded == "1 []"
    assert compiled == "3.0 True"

"""The layers import downward only, and no two modules import each other.

Every allowed dependency between modarm's parts is listed in ``ALLOWED`` (function-local
imports count: a local import is how a cycle hides; so do imports under
``if TYPE_CHECKING:``, where an upward dependency hides from the interpreter but not
from the design).  Bottom to top: errors, the file:line service (locations) and the
installed packages' entry points (installed), physics (casadi and numpy only), module types, the arm, plans and telemetry, tasks,
config, the run layer, hardware, the API, the CLI.  The plugin packages (``modarm_modules``,
``modarm_tasks``) may use anything but the CLI.
"""
from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from layering import cycles, imports, violations

ROOT = Path(__file__).resolve().parents[1]

#: one error root and the file:line of a loaded value (modarm/locations.py)
BASE = {"errors", "locations"}
#: one rule per user quantity and the output-path checks (modarm/checks.py): any layer
#: that reads user input may use them
CHECKS = {"checks"}
ALLOWED: dict[str, set[str]] = {
    "errors": set(),
    "locations": {"errors"},
    "checks": BASE,
    "mountings": BASE,   # named mountings and their rotations: the arm file checks them
    "progress": set(),   # tqdm bars, one rule for every command (modarm/progress.py)
    "plan": BASE,
    "telemetry": set(),
    # the installed packages' entry points, read as importlib.metadata reads them
    "installed": {"errors"},
    "plugins": BASE | {"installed"},
    "shipped": set(),
    "__main__": {"cli"},
    "data": set(),
    "physics": BASE | {"installed"},   # the model families are entry points
    "module": BASE | {"physics", "plugins"},
    "arm": BASE | CHECKS | {"physics", "module", "telemetry", "mountings"},
    # inverse statics (modarm inverse, target steps): the arm's statics and valve map
    "inverse": BASE | {"physics", "module", "arm", "plan"},
    "study": BASE | CHECKS | {"physics", "plots"},
    "sweep": BASE | CHECKS | {"physics", "module", "arm", "config", "study", "plots", "shipped",
                                "run"},   # the arm outcome's simulated cap opening
    "plots": BASE | CHECKS,
    "experiments": BASE | CHECKS | {"physics", "module", "config", "run", "telemetry",
                                    "shipped",    # the sample recordings by name
                                    # live motion capture (experiments/live.py) makes the
                                    # markers sensors' readings a control loop takes
                                    "control"},
    # materials from the bench (modarm materials): tester files read, laws fitted, the
    # materials files written; the module fit builds a module type's C3 model
    "lab": BASE | CHECKS | {"physics", "module", "config"},
    "tasks": BASE | {"plugins", "telemetry"},
    # closed-loop control (sensors, estimators, controllers as plugins; the loop a run
    # drives): the arm's statics and kinematics, the inverse statics as feedforward; no
    # YAML (config reads its sections) and no run layer (the sequencer drives it through
    # a small duck-typed hook), so that hardware backends can feed it readings
    "control": BASE | {"physics", "arm", "plan", "plugins", "telemetry", "inverse"},
    # parses and validates into specs, nothing else: no arm is built, no target resolved
    "config": BASE | CHECKS | {"physics", "module", "plan", "tasks", "plugins", "mountings",
                               "shipped",   # an arm or sequence file by its shipped name
                               "control"},  # the sensors:, control: and plant: schemas
    "run": BASE | CHECKS | {"plan", "telemetry", "arm", "tasks", "progress"},
    "hw": BASE | CHECKS | {"plan", "telemetry", "run", "plugins"},
    # hardware in the loop: the serial layer's sensor inputs and the closed loop's sensors,
    # both sides of the port (the host's readings; the simulated plant behind an emulator)
    "hil": BASE | {"plan", "run", "hw", "control", "config"},
    # MuJoCo export (modarm export): the 3D arm, its statics and dynamics
    "export": BASE | {"physics", "arm"},
    "api": BASE | CHECKS | {"physics", "module", "arm", "plan", "tasks", "config", "run", "hw", "study",
                   "plugins", "telemetry", "sweep", "experiments", "progress", "plots",
                   "inverse", "export", "lab", "shipped", "control", "hil"},
    "cli": BASE | CHECKS | {"physics", "module", "arm", "plan", "tasks", "config", "run", "hw", "study",
                   "plugins", "telemetry", "api", "shipped", "plots", "sweep", "experiments",
                   "progress", "inverse", "export", "lab", "control"},
}
PLUGINS = {"modarm_modules", "modarm_tasks"}
ALL_BUT_CLI = set(ALLOWED) - {"cli"}
for name in PLUGINS:
    ALLOWED[name] = ALL_BUT_CLI | PLUGINS


def test_every_import_is_allowed_and_there_are_no_cycles():
    graph = imports(ROOT)
    assert "modarm.physics.c3.model" in graph and "modarm_tasks.bottle_cap" in graph
    assert violations(graph, ALLOWED) == []
    assert cycles(graph) == []


def _tree_copy(tmp_path: Path) -> Path:
    copy = tmp_path / "tree"
    for folder in ("modarm", "modules", "tasks"):
        shutil.copytree(ROOT / folder, copy / folder, ignore=shutil.ignore_patterns("__pycache__"))
    return copy


def _new_cycles(copy: Path) -> list[list[str]]:
    """The cycles of the tree at ``copy`` that the tree itself does not have (what a
    planted import made; the tree's own are the first test's business)."""
    before = cycles(imports(ROOT))
    return [c for c in cycles(imports(copy)) if c not in before]


def test_a_planted_upward_import_is_caught(tmp_path):
    copy = _tree_copy(tmp_path)
    newton = copy / "modarm" / "physics" / "newton.py"
    # hidden inside a function, as a lazy import would be
    newton.write_text(newton.read_text() + "\n\ndef _sneaky():\n    from ..config import loader\n")
    found = violations(imports(copy), ALLOWED)
    assert found == ["modarm.physics.newton imports modarm.config.loader "
                     "('physics' may not depend on 'config')"]


def test_a_planted_upward_import_under_type_checking_is_caught(tmp_path):
    copy = _tree_copy(tmp_path)
    statics = copy / "modarm" / "arm" / "statics.py"
    # an annotation-only import is a dependency all the same
    statics.write_text(statics.read_text() + "\n\nfrom typing import TYPE_CHECKING\n"
                       "if TYPE_CHECKING:\n    from ..run.sim import SimBackend\n")
    found = violations(imports(copy), ALLOWED)
    assert found == ["modarm.arm.statics imports modarm.run.sim ('arm' may not depend on 'run')"]


def test_a_planted_cycle_under_type_checking_is_caught(tmp_path):
    copy = _tree_copy(tmp_path)
    build = copy / "modarm" / "arm" / "build.py"
    build.write_text(build.read_text() + "\n\nimport typing\n"
                     "if typing.TYPE_CHECKING:\n    from .statics import ArmState\n")
    assert violations(imports(copy), ALLOWED) == []
    assert _new_cycles(copy) == [["modarm.arm.build", "modarm.arm.statics"]]


def test_a_planted_cycle_is_caught(tmp_path):
    copy = _tree_copy(tmp_path)
    sim = copy / "modarm" / "run" / "sim.py"
    sim.write_text(sim.read_text() + "\n\ndef _calibrate():\n    from modarm.run.sequencer import Sequencer\n")
    seq = copy / "modarm" / "run" / "sequencer.py"
    seq.write_text(seq.read_text() + "\n\ndef _default():\n    from modarm.run import sim\n")
    assert violations(imports(copy), ALLOWED) == []       # both in 'run': allowed parts ...
    assert _new_cycles(copy) == [["modarm.run.sequencer", "modarm.run.sim"]]   # ... a cycle


@pytest.mark.parametrize("module,forbidden", [
    ("modarm.physics.newton, modarm.physics.continuation, modarm.physics.c3, modarm.study",
     ("yaml", "serial", "rerun", "networkx", "modarm.config", "modarm.run", "modarm.hw")),
    ("modarm.arm", ("serial", "rerun", "yaml", "modarm.run", "modarm.hw", "modarm.config")),
    ("modarm.run.sequencer, modarm.run.sim", ("serial", "rerun", "modarm.hw", "modarm.config")),
])
def test_imports_point_downward_at_run_time(module, forbidden):
    """What a layer pulls in when imported (third-party libraries included)."""
    code = (f"import sys; import {module}; "
            f"bad = sorted(m for m in sys.modules if m.split('.')[0] in {forbidden!r} "
            f"or any(m == f or m.startswith(f + '.') for f in {forbidden!r})); print(bad)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout

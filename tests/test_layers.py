"""The layers import downward only: the physics knows nothing of YAML, serial or rerun."""
import subprocess
import sys

import pytest


@pytest.mark.parametrize("module,forbidden", [
    ("modarm.physics.solver, modarm.physics.energy, modarm.physics.continuation, modarm.study",
     ("yaml", "serial", "rerun", "modarm.config", "modarm.run", "modarm.hw")),
    ("modarm.composer", ("serial", "rerun", "modarm.run", "modarm.hw")),
    ("modarm.run.sequencer, modarm.run.sim", ("serial", "rerun", "modarm.hw")),
])
def test_imports_point_downward(module, forbidden):
    code = (f"import sys; import {module}; "
            f"bad = sorted(m for m in sys.modules if m.split('.')[0] in {forbidden!r} "
            f"or any(m == f or m.startswith(f + '.') for f in {forbidden!r})); print(bad)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout

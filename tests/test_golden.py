"""Today's numbers against the golden files (tests/golden): the same to 1e-9.

The files hold the documented JSON of ``modarm study``, ``modarm arm`` for the README's
examples and ``modarm run --fast`` of the cap opening, written by the code before the
architecture issue; a refactoring must not change them.  Regenerating them is a
deliberate act (tests/golden/regenerate.py).
"""
from __future__ import annotations

import contextlib
import io
import json
import sys
from pathlib import Path

import pytest

from modarm.cli import main

GOLDEN = Path(__file__).resolve().parent / "golden"
ROOT = GOLDEN.parents[1]
sys.path.insert(0, str(GOLDEN))
from cases import CASES, VOLATILE  # noqa: E402


def differences(a, b, path="") -> list[str]:
    if isinstance(a, dict):
        # the documented JSON keeps its keys; more may be added
        if not set(b) <= set(a):
            return [f"{path}: missing keys {sorted(set(b) - set(a))}"]
        return [d for k in b if k not in VOLATILE for d in differences(a[k], b[k], f"{path}.{k}")]
    if isinstance(a, list):
        if len(a) != len(b):
            return [f"{path}: {len(a)} items, golden {len(b)}"]
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in differences(x, y, f"{path}[{i}]")]
    if isinstance(a, float) or isinstance(b, float):
        if a is None or b is None or abs(a - b) > 1e-9 * max(1.0, abs(b)):
            return [f"{path}: {a!r}, golden {b!r}"]
        return []
    return [] if a == b else [f"{path}: {a!r}, golden {b!r}"]


@pytest.mark.parametrize("stem,args", CASES, ids=[c[0] for c in CASES])
def test_same_numbers_as_the_golden_files(stem, args, tmp_path):
    out = tmp_path / f"{stem}.json"
    argv = [args[0], *[str(ROOT / a) if a.endswith(".yaml") else a for a in args[1:]], "--json", str(out)]
    with contextlib.redirect_stdout(io.StringIO()):
        assert main(argv) == 0
    found = differences(json.loads(out.read_text()), json.loads((GOLDEN / f"{stem}.json").read_text()))
    assert found == [], "\n".join(found[:20])

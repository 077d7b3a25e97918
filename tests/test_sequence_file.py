"""Sequence files: flattening, the valve map, exact error messages, mutations."""
from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings

from modarm.config.sequence import load_sequence
from modarm.errors import ConfigError
from yaml_mutations import mutated_yaml

ROOT = Path(__file__).resolve().parents[1]
ARM = ROOT / "arms" / "cap_opener.yaml"
CAP = ROOT / "sequences" / "cap_opening.yaml"


def write(tmp_path: Path, text: str, name: str = "seq.yaml") -> str:
    p = tmp_path / name
    p.write_text(text.replace("ARM", str(ARM)))
    return str(p)


def test_cap_opening_plan() -> None:
    seq = load_sequence(str(CAP))
    assert [s.name for s in seq.plan[:7]] == ["initial", "arm down", "grip", "twist", "release",
                                              "lift", "twist back"]
    assert seq.plan[0].commands["V2"].energised and seq.plan[0].commands["V3"].energised
    cycle = [s for s in seq.plan if s.cycle == 1]
    assert sum(s.duration_s for s in cycle) == pytest.approx(3.5)
    assert [s.cycle for s in seq.plan].count(4) == 6
    assert seq.duration_s == pytest.approx(1.0 + 4 * 3.5 + 2.5)
    for a, b in zip(seq.plan, seq.plan[1:]):
        assert b.planned_start_s == pytest.approx(a.planned_start_s + a.duration_s, abs=1e-9)


def test_group_names_map_to_valves(tmp_path: Path) -> None:
    path = write(tmp_path, "arm: ARM\nsettle_s: 0\nsteps:\n"
                 "  - {name: a, duration_s: 0.5, valves: {torsion_1.twist+: on, hand.grip: false}}\n")
    (step,) = load_sequence(path).plan
    assert set(step.commands) == {"V1", "V4"}
    assert step.commands["V1"].energised and step.commands["V1"].pressure_mpa == 0.4
    assert not step.commands["V4"].energised


def test_arm_override(tmp_path: Path) -> None:
    path = write(tmp_path, "steps:\n  - {duration_s: 1, valves: {V1: on}}\n")
    assert load_sequence(path, str(ARM)).plan[-1].commands["V1"].energised


ERRORS = [
    ("arm: ARM\nsteps:\n  - repeat: 2\n    steps:\n      - {duration_s: 1, valves: {V1: on}}\n"
     "      - {duration_s: 1, valves: {V9: on}}\n",
     r"seq.yaml:6: steps\[0\].steps\[1\].valves.V9: unknown valve 'V9' \(known: V1, V2, V3, V4\)$"),
    ("arm: ARM\nsteps:\n  - {duration_s: 0, valves: {V1: on}}\n",
     r"seq.yaml:3: steps\[0\].duration_s: must be > 0 and at most 604800 s \(7 days\), got 0$"),
    ("arm: ARM\nsteps:\n  - {duration_s: -1}\n",
     r"seq.yaml:3: steps\[0\].duration_s: must be > 0 and at most 604800 s \(7 days\), got -1$"),
    ("arm: ARM\nsteps:\n  - repeat: 0\n    steps: [{duration_s: 1}]\n",
     r"seq.yaml:3: steps\[0\].repeat: must be > 0, got 0$"),
    ("steps:\n  - {duration_s: 1}\n",
     r"seq.yaml:1: arm: no arm given: put `arm: path/to/arm.yaml` in the sequence or run "
     r"`modarm run ARM.yaml SEQ.yaml`$"),
    ("arm: ARM\nsteps:\n  - {duration_s: 1, valves: {V1: 0.2}}\n",
     r"seq.yaml:3: steps\[0\].valves.V1: valve V1 is on/off: use on or off, not a pressure"),
    ("arm: ARM\nsteps:\n  - {duration_s: 1, valves: {V1: 0.5}}\n",
     r"seq.yaml:3: steps\[0\].valves.V1: 0.5 MPa is above the limit of valve V1 \(0.4 MPa\)$"),
    ("arm: ARM\nsteps:\n  - {duration_s: 1, valves: {V1: maybe}}\n",
     r"seq.yaml:3: steps\[0\].valves.V1: expected on, off or a pressure in MPa, got 'maybe'$"),
    ("arm: ARM\ninitial: {lift.grip: on}\nsteps:\n  - {duration_s: 1}\n",
     r"seq.yaml:2: initial.lift.grip: unknown valve 'lift.grip' \(known: V1, V2, V3, V4\) or a group"),
    ("arm: ARM\nsteps:\n  - {name: x}\n",
     r"seq.yaml:3: steps\[0\].duration_s: a step needs duration_s"),
    ("arm: ARM\nsteps:\n  - {duration_s: 1, valves: {V1: on, torsion_1.twist+: off}}\n",
     r"seq.yaml:3: steps\[0\].valves.torsion_1.twist\+: valve V1 is set twice in one step"),
]


@pytest.mark.parametrize("text, message", ERRORS)
def test_errors(tmp_path: Path, text: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        load_sequence(write(tmp_path, text))


def test_pressure_above_limit_of_a_proportional_valve(tmp_path: Path) -> None:
    arm = ARM.read_text().replace("limit_mpa: 0.4}\n  V4", "limit_mpa: 0.3, proportional: true}\n  V4")
    (tmp_path / "arm.yaml").write_text(arm)
    path = tmp_path / "seq.yaml"
    path.write_text("arm: arm.yaml\nsteps:\n  - {duration_s: 1, valves: {V3: 0.2}}\n"
                    "  - {duration_s: 1, valves: {V3: 0.35}}\n")
    with pytest.raises(ConfigError, match=r"seq.yaml:4: steps\[1\].valves.V3: 0.35 MPa is above "
                       r"the limit of valve V3 \(0.3 MPa\)$"):
        load_sequence(str(path))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(text=mutated_yaml(CAP.read_text()))
def test_mutations_never_crash(tmp_path_factory, text: str) -> None:
    d = tmp_path_factory.mktemp("mut")
    (d / "cap.yaml").write_text(text.replace("../arms/cap_opener.yaml", str(ARM)))
    try:
        load_sequence(str(d / "cap.yaml"))
    except ConfigError:
        pass

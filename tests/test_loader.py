"""The strict YAML loader: exact messages, lines, paths, and no stray exceptions."""
from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass, field
from typing import Any, Literal, Optional

import pytest
from hypothesis import HealthCheck, given, settings

from modarm.config.loader import (check, error_at, in_range, load_csv_rows, load_file,
                                  load_text, non_negative, one_of, positive, where)
from modarm.errors import ConfigError
from yaml_mutations import mutated_yaml


# A sample schema with every supported kind of field.
@dataclass(frozen=True)
class Params:
    finger_length_mm: float = field(default=30.0, metadata={"check": positive()})
    grip: Literal["soft", "hard"] = "soft"


@dataclass(frozen=True)
class Module:
    name: str
    type: Literal["torsion", "contraction", "gripper"]
    params: Params = Params()
    pressure_mpa: Optional[float] = field(default=None, metadata={"check": non_negative()})


@dataclass(frozen=True)
class Valve:
    limit_mpa: float = field(metadata={"check": in_range(0, 0.6)})
    port: int = 0


@dataclass(frozen=True)
class Range:
    lo: float
    hi: float

    def __validate__(self, ctx):
        if self.lo >= self.hi:
            ctx.error("hi", f"must be above lo ({self.lo}), got {self.hi}")


@dataclass(frozen=True)
class Arm:
    name: str
    modules: list[Module]
    valves: dict[str, Valve] = field(default_factory=dict)
    note: str | None = None
    tilt_deg: tuple[float, ...] = ()
    origin_mm: tuple[float, float] = (0.0, 0.0)
    enabled: bool = True
    colour_code: str = field(default="red", metadata={"check": one_of("red", "blue")})
    tags: list[str] = field(default_factory=list,
                            metadata={"check": check(lambda v: len(v) <= 2, "at most 2 tags")})
    stroke: Optional[Range] = None
    extra: Any = None


ARM = """\
name: cap_opener
modules:
  - name: base
    type: torsion
  - name: mid
    type: contraction
    pressure_mpa: 0.2
  - name: hand
    type: gripper
    params:
      finger_length_mm: 45
      grip: hard
valves:
  V2: {limit_mpa: 0.4, port: 2}
  V1:
    limit_mpa: 0.3
tilt_deg: [0, 1.5, 1e3]
origin_mm: [1, 2]
stroke: {lo: 0, hi: 5}
extra: {anything: [1, two]}
"""


def load(text: str) -> Arm:
    return load_text(text, Arm, filename="arm.yaml")


def edit(old: str, new: str) -> str:
    assert old in ARM, old
    return ARM.replace(old, new, 1)


# ---------------------------------------------------------------- valid input


def test_valid_file_fills_frozen_dataclasses():
    arm = load(ARM)
    assert arm.modules[2] == Module("hand", "gripper", Params(45.0, "hard"))
    assert arm.modules[1].pressure_mpa == 0.2 and arm.modules[0].pressure_mpa is None
    assert list(arm.valves) == ["V2", "V1"]  # file order kept
    assert arm.valves["V1"] == Valve(0.3)
    assert arm.tilt_deg == (0.0, 1.5, 1000.0) and arm.origin_mm == (1.0, 2.0)
    assert isinstance(arm.modules[2].params.finger_length_mm, float)
    assert arm.extra == {"anything": [1, "two"]}
    with pytest.raises(dataclasses.FrozenInstanceError):
        arm.name = "x"  # type: ignore[misc]


def test_location_info_does_not_change_equality():
    loaded = load(ARM)
    built = dataclasses.replace(loaded)  # same fields, no location
    assert loaded == built and repr(loaded) == repr(built)
    assert dataclasses.asdict(loaded) == dataclasses.asdict(built)


def test_where_and_error_at_at_any_depth():
    arm = load(ARM)
    assert where(arm, "name") == ("arm.yaml", 1)
    assert where(arm, "modules") == ("arm.yaml", 2)
    assert where(arm.modules[2], "params") == ("arm.yaml", 10)
    assert where(arm.modules[2].params, "grip") == ("arm.yaml", 12)
    assert where(arm.valves["V1"], "limit_mpa") == ("arm.yaml", 16)
    # An absent (defaulted) field points at the mapping it would live in.
    assert where(arm.modules[0], "pressure_mpa") == ("arm.yaml", 3)
    assert str(error_at(arm.modules[2].params, "finger_length_mm", "too long")) == \
        "arm.yaml:11: modules[2].params.finger_length_mm: too long"
    assert str(error_at(arm, "valves.V1.limit_mpa", "unknown valve")) == \
        "arm.yaml:16: valves.V1.limit_mpa: unknown valve"
    assert str(error_at(arm, "modules[1]", "does not fit")) == "arm.yaml:5: modules[1]: does not fit"
    assert str(error_at(arm, "tilt_deg[2]", "too steep")) == "arm.yaml:17: tilt_deg[2]: too steep"


def test_error_at_on_instance_built_in_code():
    assert where(Valve(0.1), "limit_mpa") == (None, None)
    assert str(error_at(Valve(0.1), "limit_mpa", "bad")) == "limit_mpa: bad"


def test_slotted_dataclass_keeps_location():
    @dataclass(frozen=True, slots=True, weakref_slot=True)
    class Tiny:
        size: int

    tiny = load_text("\nsize: 3\n", Tiny, filename="t.yaml")
    assert tiny == Tiny(3) and where(tiny, "size") == ("t.yaml", 2)


# ---------------------------------------------------------------- pinned errors


@pytest.mark.parametrize("text, message", [
    (edit("45", "abc"),
     "arm.yaml:11: modules[2].params.finger_length_mm: expected a number, got 'abc'"),
    (edit("45", "'45'"),
     "arm.yaml:11: modules[2].params.finger_length_mm: expected a number, got '45'"),
    (edit("45", "true"),
     "arm.yaml:11: modules[2].params.finger_length_mm: expected a number, got true"),
    (edit("45", "[1, 2]"),
     "arm.yaml:11: modules[2].params.finger_length_mm: expected a number, got a list"),
    (edit("45", "-130"),
     "arm.yaml:11: modules[2].params.finger_length_mm: must be > 0, got -130"),
    (edit("pressure_mpa: 0.2", "pressure_mpa: -1"),
     "arm.yaml:7: modules[1].pressure_mpa: must be >= 0, got -1"),
    (edit("pressure_mpa: 0.2", "pressure_mpa: x"),
     "arm.yaml:7: modules[1].pressure_mpa: expected a number or null, got 'x'"),
    (edit("limit_mpa: 0.3", "limit_mpa: 0.9"),
     "arm.yaml:16: valves.V1.limit_mpa: must be in [0, 0.6], got 0.9"),
    (edit("port: 2", "port: 2.5"),
     "arm.yaml:14: valves.V2.port: expected an integer, got 2.5"),
    (edit("port: 2", "port: false"),
     "arm.yaml:14: valves.V2.port: expected an integer, got false"),
    (edit("type: gripper", "type: twist"),
     "arm.yaml:9: modules[2].type: expected one of 'torsion', 'contraction', 'gripper', "
     "got 'twist'"),
    (edit("name: base", "name: 12"),
     "arm.yaml:3: modules[0].name: expected a string, got 12 (quote it to mean text)"),
    (edit("type: torsion", "colour: red"),
     "arm.yaml:4: modules[0]: unknown key 'colour' (known: name, type, params, pressure_mpa)"),
    (edit("    grip: hard", "    gripp: hard"),
     "arm.yaml:12: modules[2].params: unknown key 'gripp' (known: finger_length_mm, grip); "
     "did you mean 'grip'?"),
    (edit("    type: torsion\n", ""),
     "arm.yaml:3: modules[0]: missing required key 'type'"),
    (edit("name: cap_opener\n", ""),
     "arm.yaml:1: missing required key 'name'"),
    (edit("    limit_mpa: 0.3", "    port: 1"),
     "arm.yaml:16: valves.V1: missing required key 'limit_mpa'"),
    ("name: a\nmodules: {}\n",
     "arm.yaml:2: modules: expected a list, got a mapping"),
    (edit("origin_mm: [1, 2]", "origin_mm: [1, 2, 3]"),
     "arm.yaml:18: origin_mm: expected 2 items, got 3"),
    (edit("tilt_deg: [0, 1.5, 1e3]", "tilt_deg: [0, x]"),
     "arm.yaml:17: tilt_deg[1]: expected a number, got 'x'"),
    (edit("name: cap_opener", "name: cap_opener\ncolour_code: green"),
     "arm.yaml:2: colour_code: must be one of 'red', 'blue', got 'green'"),
    (edit("name: cap_opener", "name: cap_opener\ntags: [a, b, c]"),
     "arm.yaml:2: tags: at most 2 tags, got ['a', 'b', 'c']"),
    (edit("stroke: {lo: 0, hi: 5}", "stroke:\n  lo: 5\n  hi: 1"),
     "arm.yaml:21: stroke.hi: must be above lo (5.0), got 1.0"),
    (edit("grip: hard", "grip: hard\n      grip: soft"),
     "arm.yaml:13: modules[2].params: duplicate key 'grip' (first on line 12)"),
    (ARM + "name: again\n",
     "arm.yaml:21: duplicate key 'name' (first on line 1)"),
    (edit("extra: {anything: [1, two]}", "extra: {a: 1, a: 2}"),
     "arm.yaml:20: extra: duplicate key 'a' (first on line 20)"),
    (edit("  - name: mid", "\t- name: mid"),
     "arm.yaml:5: tab character; YAML must be indented with spaces"),
    (edit("name: cap_opener", "name: [cap"),
     "arm.yaml:2: invalid YAML: expected ',' or ']', but got ':' "
     "(while parsing a flow sequence on line 1)"),
    (edit("extra: {anything: [1, two]}", "extra: !!python/object/apply:os.system [ls]"),
     "arm.yaml:20: extra: cannot read value: could not determine a constructor for the tag "
     "'tag:yaml.org,2002:python/object/apply:os.system'"),
    (ARM + "---\nname: second\n",
     "arm.yaml:21: a second YAML document starts here; expected one document per file"),
    ("", "arm.yaml:1: empty file; expected a mapping"),
    ("# only a comment\n\n", "arm.yaml:1: empty file; expected a mapping"),
    ("- name: a\n", "arm.yaml:1: expected a mapping, got a list"),
    ("just text\n", "arm.yaml:1: expected a mapping, got 'just text'"),
    ("name: a\x00\n", "arm.yaml:1: invalid YAML: character '\\x00' is not allowed"),
])
def test_error_message(text, message):
    with pytest.raises(ConfigError, match=f"^{re.escape(message)}$") as caught:
        load(text)
    assert caught.value.file == "arm.yaml"
    assert caught.value.line == int(message.split(":")[1])


def test_error_parts_are_kept_on_the_exception():
    with pytest.raises(ConfigError) as caught:
        load(edit("45", "-130"))
    err = caught.value
    assert (err.file, err.line, err.field) == ("arm.yaml", 11, "modules[2].params.finger_length_mm")
    assert err.detail == "must be > 0, got -130"
    assert isinstance(err, ValueError)


def test_unsupported_schema_type_is_a_programming_error():
    @dataclass
    class Bad:
        x: set[int]

    with pytest.raises(TypeError, match="unsupported field type"):
        load_text("x: [1]\n", Bad)


# ---------------------------------------------------------------- files


def test_load_file_names_the_file(tmp_path):
    path = tmp_path / "arm.yaml"
    path.write_text(ARM)
    assert load_file(path, Arm) == load(ARM)
    assert where(load_file(path, Arm), "name") == (str(path), 1)
    path.write_text(edit("45", "abc"))
    with pytest.raises(ConfigError, match=f"^{re.escape(str(path))}:11: modules\\[2\\]"):
        load_file(path, Arm)


def test_missing_unreadable_and_binary_files(tmp_path):
    missing = tmp_path / "nope.yaml"
    with pytest.raises(ConfigError, match=f"^{re.escape(str(missing))}: cannot read file: "
                                          "No such file or directory$"):
        load_file(missing, Arm)
    with pytest.raises(ConfigError, match="cannot read file: Is a directory$"):
        load_file(tmp_path, Arm)
    binary = tmp_path / "bin.yaml"
    binary.write_bytes(b"name: a\nnote: \xff\n")
    with pytest.raises(ConfigError, match=r"bin.yaml:2: not UTF-8 text \(byte 0xff\)$"):
        load_file(binary, Arm)


# ---------------------------------------------------------------- CSV

COLUMNS = {"pressure_mpa": float, "angle_deg": float, "sample": int}


def write(tmp_path, text):
    path = tmp_path / "cal.csv"
    path.write_text(text)
    return path


def test_csv_rows_any_column_order_and_comments(tmp_path):
    path = write(tmp_path, "# torsion module calibration\nsample,angle_deg,pressure_mpa\n"
                           "1, 0.0, 0\n\n# second sweep\n2,12.5,0.1\n")
    assert load_csv_rows(path, COLUMNS) == [
        {"pressure_mpa": 0.0, "angle_deg": 0.0, "sample": 1},
        {"pressure_mpa": 0.1, "angle_deg": 12.5, "sample": 2}]


@pytest.mark.parametrize("text, message", [
    ("pressure_mpa,angle_deg,sample\n0.1,x,1\n", "cal.csv:2: angle_deg: expected a number, got 'x'"),
    ("pressure_mpa,angle_deg,sample\n0.1,2,1.5\n",
     "cal.csv:2: sample: expected an integer, got '1.5'"),
    ("# c\npressure_mpa,angle_deg,sample,notes\n",
     "cal.csv:2: unknown column 'notes' (expected: pressure_mpa, angle_deg, sample)"),
    ("pressure_mpa,sample\n",
     "cal.csv:1: missing column 'angle_deg' (expected: pressure_mpa, angle_deg, sample)"),
    ("pressure_mpa,angle_deg,sample,sample\n", "cal.csv:1: duplicate column 'sample'"),
    ("pressure_mpa,angle_deg,sample\n0.1,2\n", "cal.csv:2: expected 3 values, got 2"),
    ("# nothing\n", "cal.csv:1: empty file; expected a header row with columns "
                    "pressure_mpa, angle_deg, sample"),
])
def test_csv_errors(tmp_path, text, message):
    path = write(tmp_path, text)
    with pytest.raises(ConfigError, match=f"^{re.escape(str(tmp_path))}/{re.escape(message)}$"):
        load_csv_rows(path, COLUMNS)


# ---------------------------------------------------------------- property test

LOCATED = re.compile(r"^arm\.yaml:(\d+): ")


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(mutated_yaml(ARM))
def test_damaged_yaml_loads_or_raises_a_located_config_error(text):
    try:
        load(text)
    except ConfigError as err:
        found = LOCATED.match(str(err))
        assert found, str(err)
        assert 1 <= int(found.group(1)) <= text.count("\n") + 2, str(err)

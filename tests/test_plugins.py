"""Module types from a third-party package plug in exactly like the built-ins.

Each test installs a tiny package the way pip leaves an installed one: a module on
``sys.path`` beside a ``*.dist-info`` folder whose ``entry_points.txt`` registers it under
``modarm.modules``.  modarm.installed rereads ``sys.path`` on every call, so nothing
but ``sys.path`` (and ``sys.modules`` for the plugin module) needs resetting.
"""
from __future__ import annotations

import importlib
import re
import sys
from pathlib import Path

import plugin_package
import pytest

from modarm.cli import main
from modarm.config.arm_file import load_arm
from modarm.errors import ConfigError
from modarm.module import ModuleType, available_types, load_type
from modarm.api import build_arm_file
from modarm.arm.loads import NO_GRAVITY, Loads
from modarm.arm.statics import loaded_state

BUILT_INS = ("contraction", "gripper", "torsion")
DOCS = Path(__file__).resolve().parents[1] / "docs" / "arm-format.md"

LABMODS = '''
"""A lab's stiffer torsion module: carbon rods along the struts."""
from __future__ import annotations

from dataclasses import dataclass, field

from modarm.config.loader import positive
from modarm_modules.torsion import TorsionModule, TorsionParams


@dataclass(frozen=True)
class StiffTorsionParams(TorsionParams):
    mass_g: float = field(default=95.0, metadata={"check": positive()})
    #: carbon rod glued along each strut, mm
    rod_diameter_mm: float = field(default=2.0, metadata={"check": positive()})


class StiffTorsion(TorsionModule):
    type_name = "stiff_torsion"
    Params = StiffTorsionParams


class NotAModule:
    """Forgot to derive from ModuleType."""
    type_name = "forgot_base"
'''

ARM = """\
name: lab_wrist
mounting: hanging
supply_mpa: 0.4
modules:
  - name: wrist
    type: stiff_torsion
    params: {rod_diameter_mm: 3}
  - {name: hand, type: gripper}
valves:
  V1: {groups: [wrist.twist+], channel: 2}
  V2: {groups: [wrist.twist-], channel: 3}
  V3: {groups: [hand.grip], channel: 4}
"""


def exactly(message: str) -> str:
    return "^" + re.escape(message) + "$"


def line_of(text: str, fragment: str) -> int:
    return text[:text.index(fragment)].count("\n") + 1


@pytest.fixture
def install(tmp_path, monkeypatch):
    """install(module_name, source, {entry_name: "module:Class"}) as an installed package."""
    installed: list[str] = []

    def run(module: str, source: str, entry_points: dict[str, str], dist: str = "labmods") -> Path:
        installed.append(module)
        return plugin_package.install(tmp_path, monkeypatch, module, source,
                                      {"modarm.modules": entry_points}, dist=dist)

    yield run
    plugin_package.uninstall(*installed)


@pytest.fixture
def labmods(install):
    return install("labmods", LABMODS, {"stiff_torsion": "labmods:StiffTorsion",
                                        "forgot_base": "labmods:NotAModule"})


def write_arm(folder: Path, text: str = ARM) -> Path:
    path = folder / "lab_arm.yaml"
    path.write_text(text, encoding="utf-8")
    return path


# ------------------------------------------------------------------ registry
def test_built_ins_are_entry_points():
    eps = available_types()
    for name in BUILT_INS:
        assert name in eps
        assert load_type(name).type_name == name


def test_plugin_listed_beside_built_ins(labmods):
    eps = available_types()
    assert set(BUILT_INS) | {"stiff_torsion", "forgot_base"} <= set(eps)
    assert eps["stiff_torsion"].value == "labmods:StiffTorsion"
    cls = load_type("stiff_torsion")
    assert issubclass(cls, ModuleType)
    assert cls.type_name == "stiff_torsion"


def test_plugin_gone_when_uninstalled(labmods, monkeypatch):
    monkeypatch.setattr(sys, "path", [p for p in sys.path if p != str(labmods)])
    importlib.invalidate_caches()
    assert "stiff_torsion" not in available_types()
    assert set(BUILT_INS) <= set(available_types())


# ------------------------------------------------------------------ an arm that uses it
def test_arm_with_plugin_loads_with_its_params(labmods):
    loaded = load_arm(str(write_arm(labmods)))
    wrist = loaded.modules[0]
    assert type(wrist).__name__ == "StiffTorsion"
    assert wrist.type_name == "stiff_torsion"
    assert wrist.params.rod_diameter_mm == 3
    assert wrist.params.mass_g == 95.0           # the plugin's default
    assert wrist.params.strut_length_mm == 130.0  # inherited from TorsionParams
    assert loaded.group_valve == {"wrist.twist+": "V1", "wrist.twist-": "V2", "hand.grip": "V3"}


def test_arm_with_plugin_solves_positive_twist(labmods):
    arm = build_arm_file(load_arm(str(write_arm(labmods))))
    assert list(arm.group_names) == ["wrist.twist+", "wrist.twist-", "hand.grip"]
    plus = loaded_state(arm, {"wrist.twist+": 0.3}, NO_GRAVITY)
    assert plus.eq.ok
    assert plus.tip_rotation_abs_deg > 10
    minus = loaded_state(arm, {"wrist.twist-": 0.3}, NO_GRAVITY)
    # twist- is the mirror arrangement: about the same twist the other way (the triangle
    # shared with the gripper breaks the mirror symmetry a little)
    assert minus.tip_rotation_abs_deg < -10
    assert abs(plus.tip_rotation_abs_deg + minus.tip_rotation_abs_deg) < 0.1 * plus.tip_rotation_abs_deg


def test_plugin_params_are_strict(labmods):
    text = ARM.replace("{rod_diameter_mm: 3}", "{rod_diameter_mm: -1}")
    path = write_arm(labmods, text)
    line = line_of(text, "params: {rod_diameter_mm")
    with pytest.raises(ConfigError, match=exactly(
            f"{path}:{line}: modules[0].params.rod_diameter_mm: must be > 0, got -1")):
        load_arm(str(path))

    text = ARM.replace("{rod_diameter_mm: 3}", "{rod_diam_mm: 3}")
    path = write_arm(labmods, text)
    with pytest.raises(ConfigError, match=exactly(
            f"{path}:{line}: modules[0].params: unknown key 'rod_diam_mm' (known: strut_length_mm, "
            f"mass_g, arrangement, rod_diameter_mm); did you mean 'rod_diameter_mm'?")):
        load_arm(str(path))


def test_plugin_group_names_checked_in_valves(labmods):
    text = ARM.replace("[wrist.twist-]", "[wrist.twist]")
    path = write_arm(labmods, text)
    with pytest.raises(ConfigError, match=exactly(
            f"{path}:{line_of(text, 'V2:')}: valves.V2.groups[0]: module 'wrist' (stiff_torsion) "
            f"has no group 'twist' (groups: twist+, twist-)")):
        load_arm(str(path))


# ------------------------------------------------------------------ mistakes
def test_plugin_not_deriving_from_module_type(labmods):
    message = ("module type 'forgot_base' (labmods:NotAModule) does not derive from "
               "modarm.module.ModuleType: did you forget to subclass it?")
    with pytest.raises(ConfigError, match=exactly(message)):
        load_type("forgot_base")
    text = ARM.replace("type: stiff_torsion", "type: forgot_base")
    path = write_arm(labmods, text)
    with pytest.raises(ConfigError, match=exactly(
            f"{path}:{line_of(text, 'type: forgot_base')}: modules[0].type: {message}")):
        load_arm(str(path))


def test_unknown_type_lists_plugins_too(labmods):
    text = ARM.replace("type: stiff_torsion", "type: stif_torsion")
    path = write_arm(labmods, text)
    available = ", ".join(sorted(set(BUILT_INS) | {"stiff_torsion", "forgot_base"} |
                                 set(available_types())))
    with pytest.raises(ConfigError, match=exactly(
            f"{path}:{line_of(text, 'type: stif_torsion')}: modules[0].type: unknown module type "
            f"'stif_torsion' (available: {available})")):
        load_arm(str(path))
    assert "stiff_torsion" in available


def test_plugin_that_fails_to_import(install, tmp_path):
    install("brokenmods", "import no_such_module_anywhere\n", {"broken": "brokenmods:Broken"},
            dist="brokenmods")
    with pytest.raises(ConfigError, match=exactly(
            "module type 'broken' failed to load from brokenmods:Broken: "
            "No module named 'no_such_module_anywhere'")):
        load_type("broken")


BROKEN = """
from modarm.module import ModuleType
from modarm_modules.torsion import TorsionParams


class NoParams(ModuleType):
    type_name = "no_params"
    groups = ("twist",)


class PlainParams(ModuleType):
    type_name = "plain_params"
    groups = ("twist",)

    class Params:
        strut_length_mm = 130.0
        mass_g = 80.0


class NoOrbits(ModuleType):
    type_name = "no_orbits"
    Params = TorsionParams
    groups = ("twist+", "twist-")
"""


@pytest.mark.parametrize("name, value, what", [
    ("no_params", "brokenmods:NoParams", "Params"),
    ("plain_params", "brokenmods:PlainParams", "Params"),
    ("no_orbits", "brokenmods:NoOrbits", "orbits"),
])
def test_plugin_missing_parts_is_a_config_error(install, capsys, name, value, what):
    # a broken third-party type must not crash the CLI: load_type checks what the
    # arm needs and names the plugin, the entry point and the missing part
    folder = install("brokenmods", BROKEN, {name: value}, dist="brokenmods")
    with pytest.raises(ConfigError, match=rf"module type '{name}' \({re.escape(value)}\).*{re.escape(what)}"):
        load_type(name)
    text = f"name: x\nmounting: hanging\nsupply_mpa: 0.4\nvalves: {{}}\nmodules:\n  - {{name: m, type: {name}}}\n"
    path = write_arm(folder, text)
    status = main(["arm", str(path)])
    err = capsys.readouterr().err
    assert status == 2, err
    assert "Traceback" not in err
    assert len(err.splitlines()) == 1, err
    assert err.startswith(f"modarm: {path}:{line_of(text, 'type:')}: modules[0].type: module type '{name}'"), err


# ------------------------------------------------------------------ the documented example
def _docs_block(language: str, first_line: str) -> str:
    blocks = re.findall(rf"```{language}\n(.*?)```", DOCS.read_text(encoding="utf-8"), re.S)
    found = [b for b in blocks if b.startswith(first_line)]
    assert len(found) == 1, f"docs/arm-format.md: one ```{language} block starting {first_line!r}"
    return found[0]


def test_docs_example_plugin_works(install):
    # the package of the docs' src layout, installed as one module of the same name
    folder = install("mylab_modarm", _docs_block("python", "# src/mylab_modarm/__init__.py"),
                     {"banded_torsion": "mylab_modarm:BandedTorsion"})
    assert "banded_torsion" in available_types()
    text = _docs_block("yaml", "# my_arm.yaml")
    loaded = load_arm(str(write_arm(folder, text)))
    assert [m.type_name for m in loaded.modules] == ["banded_torsion", "gripper"]
    arm = build_arm_file(loaded)
    assert "wrist.band_angle_deg" in arm.extra_names

    rest = loaded_state(arm, None, NO_GRAVITY).tip_rotation_abs_deg
    free = loaded_state(arm, {"wrist.twist+": 0.3}, NO_GRAVITY)
    assert free.tip_rotation_abs_deg - rest > 5
    band = free.outputs[0]["band_torque_nmm"]
    assert band < 0  # the band resists the positive twist
    k = loaded.modules[0].params.band_stiffness_nmm_per_rad
    rest_psi = loaded.modules[0].rest.q[7]
    assert band == pytest.approx(-k * (free.q[0][7] - rest_psi), rel=1e-9)

    # moving the band's slack angle at run time turns the unpressurised module towards it
    turned = loaded_state(arm, None, Loads(gravity=False, extra={"wrist.band_angle_deg": 10}))
    assert 0 < turned.tip_rotation_abs_deg - rest < 10

    # the same pressure on a plain torsion module twists further (no band)
    banded = "type: banded_torsion\n    params: {band_stiffness_nmm_per_rad: 150}"
    assert banded in text
    plain = build_arm_file(load_arm(str(write_arm(folder, text.replace(banded, "type: torsion")))))
    plain_rest = loaded_state(plain, None, NO_GRAVITY).tip_rotation_abs_deg
    plain_twist = loaded_state(plain, {"wrist.twist+": 0.3}, NO_GRAVITY).tip_rotation_abs_deg
    assert plain_twist - plain_rest > free.tip_rotation_abs_deg - rest


def test_docs_example_plugin_in_3d(install):
    """The documented plugin's energy is a law of ψ: the 3D model gives it ψ as every strut
    sees it, averaged, so the law stays symmetric (the 3D build accepts it) and a C3 state
    has the same energy in both models."""
    import numpy as np

    from modarm.arm.stability import stability
    from modarm.arm.statics import predict
    # the package of the docs' src layout, installed as one module of the same name
    folder = install("mylab_modarm", _docs_block("python", "# src/mylab_modarm/__init__.py"),
                     {"banded_torsion": "mylab_modarm:BandedTorsion"})
    loaded = load_arm(str(write_arm(folder, _docs_block("yaml", "# my_arm.yaml"))))
    c3, d3 = build_arm_file(loaded, "c3"), build_arm_file(loaded, "3d")
    _, s = predict(c3, {"wrist.twist+": 0.3}, Loads(extra={"wrist.band_angle_deg": 10}))
    _, s3 = predict(d3, {"wrist.twist+": 0.3}, Loads(extra={"wrist.band_angle_deg": 10}))
    np.testing.assert_allclose(s3.psi_deg, s.psi_deg, atol=1e-6)
    assert stability(c3, s).grad_norm < 1e-8          # the C3 state is a 3D equilibrium

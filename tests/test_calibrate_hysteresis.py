"""Hysteresis in calibration (issue 10): the gap between the thread's loading and unloading
curves (``thread.hysteresis_scale``) and the reversal stiffness are law parameters, fitted
by ``modarm calibrate`` from data with both branches through one NLP whose equilibria are
chained along each data set's path by the threads' history."""
from __future__ import annotations

import contextlib
import io
import json
import textwrap

import numpy as np
import pytest

from modarm.cli import main
from modarm.config.materials import load_materials
from modarm.errors import ConfigError
from modarm.experiments import mocap
from modarm.experiments.calibrate import DataSet, calibrate, load_dataset
from modarm.experiments.module import measured_module, sweep
from modarm.experiments.synthetic import make_recording, up_and_down
from modarm.physics.arrangements import lookup
from modarm.physics.hysteresis import ThreadHistory, history_for

OPT = lookup("(A11 A21, A12 C22)")
PATH = np.concatenate([np.linspace(0, .4, 9), np.linspace(.35, 0, 8)])
BRANCH = ("loading",) * 9 + ("unloading",) * 8
TRUTH = {"thread.hysteresis_scale": 0.6, "thread.scale": 1.2}


@pytest.fixture(scope="module")
def hyst_file(tmp_path_factory):
    d = tmp_path_factory.mktemp("hc")
    (d / "m.yaml").write_text(textwrap.dedent("""\
        thread: {natural_length_mm: 60, table: default, branch: hysteresis}
        muscle: {model: tondu_lopez}
        """))
    return d / "m.yaml"


@pytest.fixture(scope="module")
def hyst(hyst_file):
    return load_materials(hyst_file)


def _truth_sweep(materials, design):
    m = measured_module(OPT, materials.with_design(design))
    sw = sweep(m, PATH, history=history_for(m))
    assert sw.ok.all()
    return m, sw


def _loop(psi):
    return float(np.abs(psi[:9] - psi[8:][::-1]).max())


def test_the_gap_scale_is_a_parameter_of_one_compiled_energy(hyst):
    a = measured_module(OPT, hyst)
    b = measured_module(OPT, hyst.with_design({"thread.hysteresis_scale": 0.3,
                                               "thread.reversal_stiffness_n": 400.0}))
    assert a._key == b._key                         # no new graph for another law
    hs = b.layout.slices["history"]
    rows = b.default_params[hs].reshape(8, 6)
    np.testing.assert_array_equal(rows[:, 4], 400.0)
    np.testing.assert_array_equal(rows[:, 5], 0.3)
    # the loop shrinks with the gap; with no gap the way down retraces the way up
    loops = [_loop(_truth_sweep(hyst, {"thread.hysteresis_scale": h})[1].psi_deg) for h in (1.0, 0.5)]
    assert loops[0] > loops[1] > 1.0
    _, none = _truth_sweep(hyst, {"thread.hysteresis_scale": 0.0})
    plain = sweep(measured_module(OPT, load_materials(None)), PATH)
    np.testing.assert_allclose(none.q, plain.q, atol=1e-8)


def test_noise_free_hysteresis_is_fitted_exactly(hyst):
    m, sw = _truth_sweep(hyst, {"thread.hysteresis_scale": 0.6, "thread.reversal_stiffness_n": 300.0})
    ds = DataSet("exact", OPT, PATH, sw.psi_deg, sw.height_mm / m.rest.height, BRANCH)
    fit = calibrate([ds], ["thread.hysteresis_scale", "thread.reversal_stiffness_n"], hyst)
    assert fit.verified and fit.identifiable
    assert fit.values["thread.hysteresis_scale"] == pytest.approx(0.6, rel=1e-6)
    assert fit.values["thread.reversal_stiffness_n"] == pytest.approx(300.0, rel=1e-4)
    assert fit.cost < 1e-10


def test_noisy_points_on_both_branches_give_back_the_truth_within_its_errors(hyst):
    m, sw = _truth_sweep(hyst, TRUTH)
    rng = np.random.default_rng(3)
    # the scatter of mocap's psi with 0.2 mm marker noise (~0.1 deg); the gap rests on the
    # 8 unloading points (its standard error ~2 %)
    ds = DataSet("noisy", OPT, PATH, sw.psi_deg + rng.normal(scale=0.1, size=PATH.size),
                 sw.height_mm / m.rest.height + rng.normal(scale=0.0005, size=PATH.size), BRANCH)
    fit = calibrate([ds], list(TRUTH), hyst)
    assert fit.verified and fit.identifiable and not fit.warnings
    for name, true in TRUTH.items():
        assert fit.values[name] == pytest.approx(true, rel=0.05)
        assert abs(fit.values[name] - true) < 3 * fit.std_errors[name]
        assert fit.std_errors[name] < 0.05 * true
    assert -1 < fit.correlations[0, 1] < 1


def test_a_recording_with_both_branches_gives_back_the_gap_and_the_thread_scale(hyst, tmp_path):
    """mocap of a synthetic recording (random rigid motion, 0.2 mm noise, 0 -> 0.4 -> 0
    MPa), its JSON into calibrate: the truth within 5 %, and the fitted model's loop the
    size mocap measured.  (Not within 3 standard errors: ψ is measured from one noisy
    reference frame, an offset of ~0.15 deg common to every point that the residuals'
    scatter does not show.)"""
    truth = hyst.with_design(TRUTH)
    m = measured_module(OPT, truth)
    syn = make_recording(m, up_and_down(0.4, 0.05, 3), seed=11, history=ThreadHistory(m))
    res = mocap.analyse(syn.recording, arrangement=OPT, materials=truth)
    (tmp_path / "take.json").write_text(json.dumps(mocap.to_json(res)))
    ds = load_dataset(tmp_path / "take.json", OPT)
    assert set(ds.branch) == {"loading", "unloading"}
    fit = calibrate([ds], list(TRUTH), hyst)
    assert fit.verified and fit.identifiable and not fit.warnings
    for name, true in TRUTH.items():
        assert fit.values[name] == pytest.approx(true, rel=0.05)
    assert fit.materials.thread.hysteresis_scale == fit.values["thread.hysteresis_scale"]
    # the fitted model's loop is the measured one
    fitted = measured_module(OPT, fit.materials)
    again = sweep(fitted, ds.pressure_mpa, history=history_for(fitted))
    model_gap, _ = mocap.hysteresis(ds.pressure_mpa, again.psi_deg, np.array(ds.branch))
    assert model_gap == pytest.approx(res.summary["hysteresis_psi_deg"], abs=0.5)


def test_hysteresis_parameters_need_hysteretic_materials_and_both_branches(hyst, materials):
    m, sw = _truth_sweep(hyst, {})
    both = DataSet("d", OPT, PATH, sw.psi_deg, sw.height_mm / m.rest.height, BRANCH)
    with pytest.raises(ConfigError, match=r"^--fit: thread.hysteresis_scale: the materials' thread has no "
                                          r"hysteresis \(give materials with thread.branch: hysteresis\)$"):
        calibrate([both], ["thread.hysteresis_scale"], materials)
    up = DataSet("d", OPT, PATH[:9], sw.psi_deg[:9], both.height_ratio[:9], BRANCH[:9])
    with pytest.raises(ConfigError, match=r"^--fit: thread.reversal_stiffness_n: the data have no unloading "
                                          r"points; the hysteresis shows only when the pressure falls again$"):
        calibrate([up], ["thread.reversal_stiffness_n"], hyst)


def _run(*argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main([str(a) for a in argv])
    return code, out.getvalue(), err.getvalue()


def test_the_cli_fits_the_gap_and_writes_a_file_every_command_takes(hyst, hyst_file, tmp_path):
    m, sw = _truth_sweep(hyst, {"thread.hysteresis_scale": 0.5})
    rows = ["pressure_mpa,psi_deg,height_ratio,branch"] + [
        f"{p},{sw.psi_deg[i]:.5f},{sw.height_mm[i] / m.rest.height:.6f},{BRANCH[i]}" for i, p in enumerate(PATH)]
    (tmp_path / "d.csv").write_text("\n".join(rows) + "\n")
    code, out, err = _run("calibrate", tmp_path / "d.csv", "--arrangement", OPT.name, "--materials", hyst_file,
                          "--fit", "thread.hysteresis_scale", "--out", tmp_path / "fitted.yaml",
                          "--json", tmp_path / "fit.json")
    assert code == 0, err
    fit = json.loads((tmp_path / "fit.json").read_text())
    assert fit["fitted"][0]["value"] == pytest.approx(0.5, rel=1e-3)
    again = load_materials(tmp_path / "fitted.yaml")
    assert again.thread.hysteresis_scale == pytest.approx(0.5, rel=1e-3)
    assert again.thread.reversal_n == 200.0
    # the study takes the file (C3; its 3D check says why it is skipped)
    code, out, err = _run("study", "--materials", tmp_path / "fitted.yaml", "--arrangement", OPT.name)
    assert code == 0
    lines = [line for line in err.splitlines() if not line.startswith("modarm: compiling")]
    assert lines == ["modarm: note: no 3D stability check: the materials' thread hysteresis is "
                     "modelled in the C3 model only"]


def test_bad_hysteresis_values_in_a_materials_file(tmp_path):
    def load(line):
        (tmp_path / "m.yaml").write_text(f"thread: {{natural_length_mm: 60, table: default, {line}}}\n"
                                         "muscle: {model: tondu_lopez}\n")
        return load_materials(tmp_path / "m.yaml")
    with pytest.raises(ConfigError, match=r"m.yaml:1: thread.hysteresis_scale: only with branch: hysteresis "
                                          r"\(branch is loading\)$"):
        load("hysteresis_scale: 0.5")
    with pytest.raises(ConfigError, match=r"m.yaml:1: thread.hysteresis_scale: 20 makes the unloading curve "
                                          r"f_l - h \(f_l - f_u\) fall or go negative: at most 9\.99 for this table$"):
        load("branch: hysteresis, hysteresis_scale: 20")
    assert load("branch: hysteresis, hysteresis_scale: 0").thread.hysteresis_scale == 0.0


def test_an_arm_of_hysteretic_threads_is_c3_only_and_says_so(hyst_file, tmp_path):
    from modarm.shipped import shipped
    arm = tmp_path / "arm.yaml"
    arm.write_text(f"materials: {hyst_file}\n" + shipped("arms", "cap_opener.yaml").read_text())
    code, out, err = _run("arm", arm, "--pressure", "torsion_1.twist+=0.3")
    assert code == 0
    assert ("  no 3D stability check: module 'torsion_1' has thread hysteresis, modelled in the C3 "
            "model only") in out.splitlines()
    code, out, err = _run("arm", arm, "--model", "3d")
    assert code == 2
    assert err.splitlines()[-1] == ("modarm: module 'torsion_1': thread hysteresis (branch: hysteresis) "
                                    "is modelled in the C3 model only; use thread branch loading, "
                                    "unloading or mean for the 3D model")

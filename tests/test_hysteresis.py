"""Thread hysteresis in the model: loading curve while a thread lengthens, unloading while
it shortens; every state a verified minimum; a 0 → 0.4 → 0 MPa sweep shows a loop that
modarm mocap measures on a recording of it."""
from __future__ import annotations

import dataclasses
import textwrap

import numpy as np
import pytest

from modarm.config.materials import default_thread_table_path, load_materials, read_thread_table
from modarm.experiments import mocap
from modarm.experiments.module import measured_module, sweep
from modarm.experiments.synthetic import make_recording, up_and_down
from modarm.physics.arrangements import lookup
from modarm.physics.hysteresis import ThreadHistory, crossings, tension
from modarm.physics.materials import ThreadFit

OPT = lookup("(A11 A21, A12 C22)")
PATH = np.concatenate([np.linspace(0, .4, 9), np.linspace(.35, 0, 8)])


@pytest.fixture(scope="module")
def hysteretic(tmp_path_factory):
    d = tmp_path_factory.mktemp("h")
    (d / "m.yaml").write_text(textwrap.dedent("""\
        thread: {natural_length_mm: 60, table: default, branch: hysteresis, reversal_stiffness_n: 200}
        muscle: {model: tondu_lopez}
        """))
    return load_materials(d / "m.yaml")


def test_the_law_follows_loading_up_and_unloading_down(hysteretic):
    th = hysteretic.thread
    fl, fu, K = th.fit, th.unloading, th.reversal_n
    la, fa = 1.4, float(fl.load(1.4))              # on the loading curve
    lam = np.array([1.2, 1.399, 1.4, 1.41, 1.6])
    f = tension(fl, fu, K, lam, la, fa)
    np.testing.assert_allclose(f[3:], fl.load(lam[3:]), rtol=1e-12)       # lengthening: loading
    assert f[0] == pytest.approx(float(fu.load(1.2)), rel=1e-12)          # shortened far: unloading
    assert fu.load(1.399) < f[1] < fl.load(1.399)                          # turning: in between
    ldn, lup = crossings(fl, fu, K, np.array([la]), np.array([fa]))
    assert lup[0] == pytest.approx(la, abs=1e-9)
    assert fa + K * (ldn[0] - la) == pytest.approx(float(fu.load(ldn[0])), abs=1e-9)


def test_a_sweep_up_and_down_shows_hysteresis_and_every_state_is_a_minimum(hysteretic, materials):
    m = measured_module(OPT, hysteretic)
    sw = sweep(m, PATH, history=ThreadHistory(m))
    assert sw.ok.all()                 # each a verified minimum of its history's energy
    up, down = sw.psi_deg[:9], sw.psi_deg[8:][::-1]
    gap = np.abs(up - down).max()
    assert gap > 2.0
    # without hysteresis the way down retraces the way up
    plain = sweep(measured_module(OPT, materials), PATH)
    np.testing.assert_allclose(plain.psi_deg[:9], plain.psi_deg[8:][::-1], atol=1e-6)
    # 4x finer steps, the same states but for threads that turn within a coarse step
    fine = np.concatenate([np.linspace(0, .4, 33), np.linspace(.3875, 0, 32)])
    sf = sweep(m, fine, history=ThreadHistory(m))
    np.testing.assert_allclose(sf.psi_deg[::4], sw.psi_deg, atol=0.02)


def test_equal_curves_are_the_plain_model(materials):
    same = dataclasses.replace(materials, thread=dataclasses.replace(materials.thread,
                                                                     unloading=materials.thread.fit))
    m = measured_module(OPT, same)
    a = sweep(m, PATH, history=ThreadHistory(m))
    b = sweep(measured_module(OPT, materials), PATH)
    np.testing.assert_allclose(a.q, b.q, atol=1e-8)


def test_mocap_measures_the_model_loop(hysteretic):
    m = measured_module(OPT, hysteretic)
    syn = make_recording(m, up_and_down(0.4, 0.05, 2), seed=4, history=ThreadHistory(m))
    res = mocap.analyse(syn.recording, arrangement=OPT, materials=hysteretic)
    assert res.model["hysteresis"] is True
    assert res.summary["hysteresis_psi_deg"] == pytest.approx(res.model["hysteresis_psi_deg"], abs=0.5)
    assert res.summary["hysteresis_psi_deg"] > 2.0
    assert res.model["rms_psi_deg"] < 0.3


def test_reversal_stiffness_must_exceed_the_curves(tmp_path):
    (tmp_path / "m.yaml").write_text("thread: {natural_length_mm: 60, table: default, branch: hysteresis, "
                                     "reversal_stiffness_n: 5}\nmuscle: {model: tondu_lopez}\n")
    from modarm.errors import ConfigError
    with pytest.raises(ConfigError, match=r"m.yaml:1: thread.reversal_stiffness_n: must exceed the thread "
                                          r"curves' steepest slope \(15.\d N per unit length\), got 5$"):
        load_materials(tmp_path / "m.yaml")


def test_the_3d_model_says_it_has_no_hysteresis(hysteretic):
    from modarm.physics.full3d import Full3DModel, sets_from_orbits
    with pytest.raises(ValueError, match="modelled in the C3 model only"):
        Full3DModel(130.0, hysteretic, sets_from_orbits(list(OPT.orbits), [0, 0]))


def test_the_default_table_has_both_branches():
    lam, load = read_thread_table(default_thread_table_path(), "unloading")
    fu = ThreadFit.fit(lam[lam >= 1], load[lam >= 1])
    assert fu.load(2.0) == pytest.approx(0.9 * 9.1542, rel=0.01)   # the table's assumed 0.9 x loading

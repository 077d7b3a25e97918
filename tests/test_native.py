"""The native arm kernel (modarm/physics/native.c): the same evaluation and Newton
iteration as the Python ones, to rounding, and the Python path wherever it does not
apply."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from modarm.api import load_arm
from modarm.physics import native
from modarm.physics import newton as nw


@pytest.fixture(scope="module")
def cap_arm():
    arm = load_arm("arms/cap_opener.yaml")
    if arm.model.assembly.native() is None:
        pytest.fail("the cap opener has no native kernel (no compiler? MODARM_JIT=0?)")
    return arm


def _states(arm, count=12, seed=3):
    """Solved states under several loads, and random states around them (contact on
    and off between the struts)."""
    rng = np.random.default_rng(seed)
    m = arm.model
    out = []
    for mpa in (0.0, 0.2, 0.4):
        st = arm.solve({g: mpa for g in arm.group_names}, torque_nmm=20.0 * mpa)
        out.append((st.x.copy(), st.params.copy()))
        for _ in range(count // 3):
            out.append((st.x + rng.normal(size=m.n) * 0.03 * m.scale, st.params.copy()))
    return out


def test_native_evaluation_is_the_python_one(cap_arm):
    A = cap_arm.model.assembly
    kernel = A.native()
    actives = set()
    for x, p in _states(cap_arm):
        U0, G0, H0 = A.evaluate_python(x, p)
        pieces = A.U.copy()
        U1, G1, H1 = kernel(x, p)
        # the same operations in the same order but the energy's sum (sequential here,
        # numpy's pairwise there): a few units in the last place at most
        assert U1 == pytest.approx(U0, rel=1e-14, abs=1e-12)
        np.testing.assert_allclose(G1, G0, rtol=0, atol=1e-12 * max(1.0, np.abs(G0).max()))
        np.testing.assert_allclose(H1, H0, rtol=0, atol=1e-12 * max(1.0, np.abs(H0).max()))
        np.testing.assert_array_equal(A.U, pieces)         # the pieces' own energies, in place
        actives.add(kernel.active)
    assert len(actives) >= 3            # contact sets of several kinds were compared


def test_native_newton_takes_the_python_steps(cap_arm, monkeypatch):
    m = cap_arm.model
    pb = m.problem
    python = dataclasses.replace(pb, kernel=None)
    rng = np.random.default_rng(7)
    for x, p in _states(cap_arm, count=6):
        start = x + rng.normal(size=m.n) * 0.05 * m.scale
        a, b = nw.newton(python, start, p), nw.newton(pb, start, p)
        assert (a.status, a.iterations, a.message) == (b.status, b.iterations, b.message)
        assert a.status == "ok"
        np.testing.assert_allclose(b.x, a.x, rtol=0, atol=1e-9)
        assert b.grad_norm < nw.GRAD_TOL


def test_native_hands_an_indefinite_step_back_to_python(cap_arm, monkeypatch):
    """Where Newton's direction needs the Hessian's eigenvalues the kernel stops and the
    Python iteration continues from its state: the same answer as Python throughout."""
    m = cap_arm.model
    pb = m.problem
    python = dataclasses.replace(pb, kernel=None)
    shifted = []
    real = nw._direction

    def direction(Hs, gs):
        shifted.append(not gs @ -nw._solve(Hs, gs) < 0)
        return real(Hs, gs)
    monkeypatch.setattr(nw, "_direction", direction)
    codes = []
    real_newton = native.NativeAssembly.newton

    def kernel_newton(self, *args):
        out = real_newton(self, *args)
        codes.append(out[0])
        return out
    monkeypatch.setattr(native.NativeAssembly, "newton", kernel_newton)
    st = cap_arm.solve({g: 0.3 for g in cap_arm.group_names})
    rng = np.random.default_rng(11)
    for _ in range(40):     # starts that converge (a failed run's wandering is chaotic)
        start = st.x + rng.normal(size=m.n) * 0.1 * m.scale
        shifted.clear()
        a = nw.newton(python, start, st.params)
        if any(shifted) and a.status == "ok":
            break
    else:
        pytest.fail("no start with an indefinite Newton matrix found")
    b = nw.newton(pb, start, st.params)
    assert codes[-1] == native.DIRECTION_IN_PYTHON
    assert (a.status, a.iterations) == (b.status, b.iterations)
    np.testing.assert_allclose(b.x, a.x, rtol=0, atol=1e-9)


def test_no_native_kernel_without_compiled_pieces_or_for_pair_sets(cap_arm, monkeypatch):
    A = cap_arm.model.assembly
    monkeypatch.setenv("MODARM_NATIVE", "0")
    assert native.native_assembly(A) is None
    monkeypatch.delenv("MODARM_NATIVE")
    assert native.native_assembly(A) is not None
    arm3 = load_arm("arms/cap_opener.yaml", model="3d")
    assert arm3.model.assembly.pair_sets and native.native_assembly(arm3.model.assembly) is None


def test_native_dynamic_step_is_the_python_one(cap_arm):
    """The dynamic step in C (native.c: modarm_dyn_step) against the Python step from
    the same states: a damped arm under a pressure step, contact on and off."""
    from modarm.arm.dynamics import ArmDynamics
    from modarm.physics.dynamics import DynamicState, VariationalIntegrator
    dyn = ArmDynamics(cap_arm)
    fast = dyn.integrator
    slow = VariationalIntegrator(cap_arm.model, dyn.Mv, dyn.elements, use_native=False)
    assert fast.damped
    rest = cap_arm.solve({g: 0.0 for g in cap_arm.group_names})
    p = cap_arm.params({g: 0.35 for g in cap_arm.group_names}, torque_nmm=5.0)
    st = DynamicState(0.0, rest.x.copy(), np.zeros(cap_arm.model.n))
    worst_x = worst_mu = 0.0
    for _ in range(40):
        a = slow.step(st, p, 0.002)
        fast._last = None                   # its geometry from the same state as the slow one's
        b = fast.step(st, p, 0.002)
        worst_x = max(worst_x, float(np.abs(b.x - a.x).max()))
        worst_mu = max(worst_mu, float(np.abs(b.mu - a.mu).max() / max(1.0, np.abs(a.mu).max())))
        st = a
    assert fast._native is not None and slow._native is None
    assert fast.iterations == slow.iterations
    assert float(np.abs(st.x - rest.x).max()) > 1.0     # it moved
    assert worst_x < 1e-9 and worst_mu < 1e-9


def test_native_stability_test_decides_as_python(cap_arm):
    """The kernel tests a converged answer's Hessian itself (Cholesky of the scaled,
    shifted H, as newton._positive_definite): minima and saddles are told apart as in
    Python."""
    m = cap_arm.model
    pb = m.problem
    python = dataclasses.replace(pb, kernel=None)
    st = cap_arm.solve({g: 0.3 for g in cap_arm.group_names})
    rng = np.random.default_rng(5)
    seen = set()
    for _ in range(60):
        start = st.x + rng.normal(size=m.n) * 0.25 * m.scale
        a, b = nw.newton(python, start, st.params), nw.newton(pb, start, st.params)
        assert a.status == b.status
        if b.status in ("ok", "saddle"):
            with np.errstate(all="ignore"):     # a failed factor is NaN, not an error
                assert nw._positive_definite(b.hessian_scaled) == (b.status == "ok")
        seen.add(b.status)
        if {"ok", "saddle"} <= seen:
            break
    assert {"ok", "saddle"} <= seen


def test_native_study_is_the_lockstep_one(monkeypatch):
    """The study's lock-step Newton (newton_batch) row by row in C against the mapped
    Python iteration: the same branches, end states and iterations."""
    from modarm.config.materials import default_materials
    from modarm.physics.newton import MappedFGH
    from modarm.study import StudyConfig, run_study, study_energy
    cfg = StudyConfig(default_materials())
    energy = study_energy(cfg)
    fast = run_study(cfg, energy=energy, check_3d=False)
    monkeypatch.setattr(MappedFGH, "native", lambda self: None)
    slow = run_study(cfg, energy=energy, check_3d=False)
    assert len(fast.results) == len(slow.results) == 27
    ends = 0
    for a, b in zip(slow.results, fast.results):
        assert a.arrangement.name == b.arrangement.name and a.end_reason == b.end_reason
        if a.branch is None:
            continue
        assert len(a.branch.points) == len(b.branch.points)
        for pa, pb in zip(a.branch.points, b.branch.points):
            assert (pa.eq.status, pa.eq.iterations) == (pb.eq.status, pb.eq.iterations)
            np.testing.assert_allclose(pb.eq.x, pa.eq.x, rtol=0, atol=1e-10)
        ends += 1
    assert ends >= 20
    assert fast.optimum == slow.optimum == ("(A11 A21, A12 C22)", "(A11 B21, A12 A22)")

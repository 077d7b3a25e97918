"""Long arms: the Hessian's envelope (modarm/physics/engine/banded.py) against the dense
factorizations, in both engines and both model families.

The pattern the assembly derives from its pieces' coordinate maps is checked against
CasADi's own sparsity of the whole energy's Hessian (not assumed); the envelope's
solve and stability test are held to the dense ones on real arms' Hessians (8 and 16
modules, C3 and 3D, the hold spring off and on), the Python engine's (LAPACK's band
Cholesky) to the native kernel's (its envelope loops), and an indefinite matrix is
reported indefinite by every one of them.
"""
from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from modarm.api import load_arm
from modarm.arm.loads import Loads
from modarm.arm.statics import loaded_state
from modarm.physics import newton as nw
from modarm.physics.engine import banded, native
from modarm.physics.engine.protocol import PD_TOL
from modarm.physics.engine.python import PythonEngine, cholesky_solve, positive_definite


def arm_yaml(k: int, interface: str = "vertex") -> str:
    """``k`` modules alternating torsion and contraction (bench/scaling_bench.py's arms)."""
    kinds = ["torsion" if i % 2 == 0 else "contraction" for i in range(k)]
    names = [f"{kind[0]}{i + 1}" for i, kind in enumerate(kinds)]
    groups = {"twist+": [], "twist-": [], "contract": []}
    for n, kind in zip(names, kinds):
        for g in (("twist+", "twist-") if kind == "torsion" else ("contract",)):
            groups[g].append(f"{n}.{g}")
    lines = [f"name: long_{k}", "mounting: hanging", "base: free", "supply_mpa: 0.4", "modules:"]
    lines += [f"  - {{name: {n}, type: {kind}}}" for n, kind in zip(names, kinds)]
    lines.append(f"interfaces: [{', '.join([interface] * (k - 1))}]")
    lines.append("valves:")
    for v, (g, members) in enumerate(groups.items()):
        lines.append(f"  V{v + 1}: {{groups: [{', '.join(members)}], channel: {v + 2}, limit_mpa: 0.4}}")
    return "\n".join(lines) + "\n"


def _load(tmp_path_factory, k: int, model: str, interface: str = "vertex"):
    path = tmp_path_factory.mktemp(f"arm{k}{model}{interface}") / f"long_{k}.yaml"
    path.write_text(arm_yaml(k, interface))
    arm = load_arm(path, model=model)
    if interface == "vertex":     # (a 3D plate piece is interpreted: the Python engine)
        assert arm.model.assembly.engine.name == "native", "the tests compile (MODARM_COMPILE=wait)"
    return arm


@pytest.fixture(scope="module", params=[("c3", 8), ("c3", 16), ("3d", 8), ("3d", 16)],
                ids=lambda p: f"{p[0]}-{p[1]}")
def long_arm(request, tmp_path_factory):
    model, k = request.param
    return _load(tmp_path_factory, k, model)


_HESSIANS: dict[tuple, list] = {}


def _scaled_hessians(arm, hold: bool = False, seed: int = 3):
    """(Hs, gs) at solved states of the arm (valves at 0, 0.2 and 0.4 MPa) and at
    states around them: the scaled Hessian the stability test factorizes and the scaled
    gradient Newton's direction solves for.  Solved once per arm (the module's arms
    live as long as the module's tests), as copies for each caller."""
    key = (id(arm), hold, seed)
    if key not in _HESSIANS:
        _HESSIANS[key] = (arm, _solve_scaled_hessians(arm, hold, seed))
    return [(Hs.copy(), gs.copy()) for Hs, gs in _HESSIANS[key][1]]


def _solve_scaled_hessians(arm, hold: bool, seed: int):
    m = arm.model
    _, ss, ss_l2, _ = m.problem._scaling
    rng = np.random.default_rng(seed)
    out = []
    for mpa in (0.0, 0.2, 0.4):
        loads = Loads(hold_stiffness=1e5) if hold else Loads()
        st = loaded_state(arm, {g: mpa for g in arm.group_names if not g.endswith("twist-")}, loads)
        for x in (st.x, st.x + rng.normal(size=m.n) * 0.002 * m.scale):
            _, g, H = m.assembly.engine.evaluate(x, st.params)
            out.append((H * ss_l2, g * m.scale))
    return out


def _close(a, b, rel=1e-9):
    assert np.linalg.norm(a - b) <= rel * np.linalg.norm(b), (np.linalg.norm(a - b), np.linalg.norm(b))


# ------------------------------------------------------------------ the pattern
@pytest.mark.parametrize("model", ["c3", "3d"])
def test_the_envelope_holds_casadis_own_hessian_sparsity(model, tmp_path_factory):
    """Every structural non-zero of the whole energy's Hessian (CasADi's sparsity of the
    symbolic energy, every piece and strut pair in it) lies in the wide profile's
    envelope; the narrow one leaves out exactly the entries its test checks; and the
    band is local: a few modules' coordinates wide, not the arm's."""
    arm = _load(tmp_path_factory, 8, model)
    asm = arm.model.assembly
    n = asm.n
    f = asm.energy_function()
    x, p = ca.SX.sym("x", n), ca.SX.sym("p", asm.n_params)
    # the Hessian's sparsity as CasADi propagates it (the gradient's Jacobian pattern,
    # without forming the Hessian's expressions)
    sp = ca.jacobian_sparsity(ca.gradient(f(x, p), x), x)
    rows, cols = np.array(sp.get_triplet()[0]), np.array(sp.get_triplet()[1])
    env = asm.structure
    assert env.profiles, "an 8-module arm is factorized on its envelope"
    for prof in env.profiles:
        pos = np.empty(n, int)
        pos[prof.perm] = np.arange(n)
        i, j = np.maximum(pos[rows], pos[cols]), np.minimum(pos[rows], pos[cols])
        outside = j < prof.first[i]
        # what lies outside is exactly what the profile's test requires to be zero
        assert set((rows[outside] * n + cols[outside]).tolist()) <= set(prof.zero.tolist())
        assert not len(prof.zero) or outside.any()
    narrowest = env.profiles[0]
    per_module = n / 8
    assert narrowest.band <= 3 * per_module < n / 2
    if model == "c3":
        # the chain's hold spring (Σψ)² couples every module's ψ: CasADi says so too,
        # and the narrow profile leaves those out (the hold off: zero there)
        psi = [k for k, name in enumerate(arm.model.coord_names) if name.endswith(".psi")]
        assert {(a, b) for a in psi for b in psi} <= set(zip(rows.tolist(), cols.tolist()))
        assert len(env.profiles[0].zero) > 0


def test_every_declared_hessian_holds_casadis_own_sparsity(tmp_path_factory):
    """A piece that declares which of its coordinates its Hessian couples
    (``Piece.hessian``: the rest is neither scattered nor in the envelope) declares every
    structural non-zero of its energy's Hessian, as CasADi propagates it; the C3 chain
    declares its ψ (the hold spring couples them all), not its heights (it is linear in
    them)."""
    arm = _load(tmp_path_factory, 8, "c3")
    declared = [pc for pc in arm.model.assembly.pieces if pc.hessian is not None]
    assert [pc.name for pc in declared] == ["chain"]
    for pc in declared:
        f = pc.energy()
        q, p = ca.SX.sym("q", f.size1_in(0)), ca.SX.sym("p", f.size1_in(1))
        sp = ca.jacobian_sparsity(ca.gradient(f(q, p), q), q)
        rows, cols = sp.get_triplet()
        allowed = set(pc.hessian)
        assert set(rows) <= allowed and set(cols) <= allowed, pc.name
        assert len(allowed) < f.size1_in(0)                 # a declaration that leaves out
        if pc.name == "chain":
            assert {(a, b) for a in allowed for b in allowed} == set(zip(rows, cols))


def test_short_arms_stay_dense_long_ones_take_the_envelope(tmp_path_factory):
    """The rule: an envelope where it costs at most DENSE_SHARE of the dense
    factorization and the arm has ENVELOPE_MIN coordinates; the cap opener's C3 arm
    (29 coordinates) keeps its dense factorizations."""
    from pathlib import Path
    cap = load_arm(Path(__file__).resolve().parents[1] / "arms" / "cap_opener.yaml")
    assert cap.model.n < banded.ENVELOPE_MIN and cap.model.assembly.structure.profiles == ()
    for k in (8, 16):
        env = _load(tmp_path_factory, k, "c3").model.assembly.structure
        n = env.n
        assert env.profiles and all(p.cost <= banded.DENSE_SHARE * n ** 3 / 6 for p in env.profiles)
    # the narrow profile's cost grows with the length, the dense one's with its cube
    c8, c16 = (_load(tmp_path_factory, k, "c3").model.assembly.structure.profiles[0].cost for k in (8, 16))
    assert c16 / c8 < 2.5


# ------------------------------------------------------------------ banded against dense
def test_banded_and_dense_factorizations_agree(long_arm):
    """On the arm's real Hessians: the envelope's solve (Python: LAPACK's band Cholesky;
    native: the kernel's envelope loops) against the dense LU solve, to 1e-9 relative;
    the stability test's answer the same four ways."""
    env = long_arm.model.assembly.structure
    lib = native.kernel()
    n = long_arm.model.n
    fast, dense = native.NativeFactor(lib, n, env), native.NativeFactor(lib, n, None)
    answers = []
    for Hs, gs in _scaled_hessians(long_arm):
        profile = env.choose(Hs)
        assert profile is not None                         # the hold is off: banded
        pd = positive_definite(Hs, PD_TOL, 64)             # dense, as before
        assert pd == (np.linalg.eigvalsh(Hs)[0] > PD_TOL * max(1.0, np.abs(Hs.diagonal()).max()))
        assert positive_definite(Hs, PD_TOL, 64, env) == pd
        assert fast.positive_definite(Hs, PD_TOL) == pd and fast.profile_used >= 0
        assert dense.positive_definite(Hs, PD_TOL) == pd
        answers.append(pd)
        exact = np.linalg.solve(Hs, gs)
        if pd:
            _close(env.solve(Hs, gs), exact)
            _close(-fast.direction(Hs, gs), exact)
            assert fast.profile_used == env.profiles.index(profile)
        else:                                              # no Cholesky: the LU solve
            assert env.solve(Hs, gs) is None
        d = dense.direction(Hs, gs)
        assert dense.profile_used == -1
        if pd or d is not None:
            _close(-d, exact)
    assert answers[0] and answers[2] and answers[4]        # the solved states are stable


def test_an_indefinite_matrix_is_indefinite_to_every_factorization(long_arm):
    """A real Hessian shifted so that one eigenvalue is negative (the same pattern): no
    envelope solve, and 'not positive definite' from the envelope and the dense tests of
    both engines; the native kernel's direction hands it to Python's eigen-shift or
    solves it by LU, never by the failed Cholesky."""
    env = long_arm.model.assembly.structure
    lib = native.kernel()
    n = long_arm.model.n
    fast, dense = native.NativeFactor(lib, n, env), native.NativeFactor(lib, n, None)
    Hs, gs = _scaled_hessians(long_arm)[2]
    w = np.linalg.eigvalsh(Hs)
    bad = Hs - (w[0] + 1e-6 * np.abs(w).max()) * np.eye(n)   # the lowest < 0, well past rounding
    assert env.choose(bad) is not None and env.solve(bad, gs) is None
    with np.errstate(all="ignore"):       # as the solver calls it: a failed factor is NaN
        assert not positive_definite(bad, PD_TOL, 64) and not positive_definite(bad, PD_TOL, 64, env)
    assert not fast.positive_definite(bad, PD_TOL) and fast.profile_used >= 0
    assert not dense.positive_definite(bad, PD_TOL)
    d = fast.direction(bad, gs)
    if d is not None:                                       # the LU solve, downhill
        _close(-d, np.linalg.solve(bad, gs))
        assert gs @ d < 0


def test_an_indefinite_newton_step_is_the_band_lu_solve_in_both_engines(long_arm):
    """Where the envelope's Cholesky fails (H indefinite) Newton's LU step is LAPACK's
    band LU (``dgbsv``) on the profile's band, not the dense LU (a long arm's static
    solve's last n³): the dense solution to 1e-9, and the native kernel's step the
    Python engine's to rounding (both hand dgbsv the same band)."""
    from modarm.physics.engine.python import direction
    env = long_arm.model.assembly.structure
    lib = native.kernel()
    n = long_arm.model.n
    fast = native.NativeFactor(lib, n, env)
    Hs, _ = _scaled_hessians(long_arm)[2]
    w = np.linalg.eigvalsh(Hs)
    bad = Hs - (w[0] + 1e-6 * np.abs(w).max()) * np.eye(n)     # the lowest < 0
    lam, v = np.linalg.eigh(bad)
    up = lam > 1e-6 * np.abs(lam).max()                         # well above zero
    assert lam[0] < 0 and up.sum() > n // 2 and env.solve(bad, v[:, 0]) is None
    profile = env.choose(bad)
    along = v[:, up] @ np.linspace(1.0, 2.0, up.sum())
    for rhs in (along, np.sin(np.arange(n) + 1.0)):
        exact = np.linalg.solve(bad, rhs)
        _close(env.lu_solve(bad, rhs, profile), exact)
    # a gradient along the positive eigenvectors: the LU step is downhill, and taken
    gs = bad @ along
    exact = np.linalg.solve(bad, gs)
    d_native = fast.direction(bad, gs)
    assert d_native is not None and fast.profile_used == env.profiles.index(profile)
    _close(-d_native, exact)
    d_python = direction(bad, gs, np.inf, 64, env)
    _close(d_native, d_python, 1e-13)
    assert gs @ d_native < 0


def test_the_eigen_shifted_direction_by_the_band_is_the_dense_ones(long_arm):
    """Where H is indefinite Newton goes along (H + σI)⁻¹ g: on the envelope by the band's
    eigenvalues (``dsbev``) and Cholesky factor, the same vector as the dense
    eigendecomposition's Σ vᵢ (vᵢ·g)/(λᵢ + σ), to the conditioning the 1e-6 shift leaves
    (~1e6 × rounding), and downhill; ``direction`` takes it there, and the dense path
    elsewhere (no profile: a short arm) is the eigendecomposition as before."""
    from modarm.physics.engine.python import SHIFT, direction
    env = long_arm.model.assembly.structure
    n = long_arm.model.n
    Hs, gs = _scaled_hessians(long_arm)[2]
    w = np.linalg.eigvalsh(Hs)
    for depth in (0.5, 5.0):                  # the lowest eigenvalue pushed below zero
        bad = Hs - (w[0] + depth * (w[1] - w[0] + 1.0)) * np.eye(n)
        lam, v = np.linalg.eigh(bad)
        assert lam[0] < 0
        _close(np.sort(env.eigenvalues(bad, env.choose(bad))), lam, 1e-12)
        shift = -lam[0] + SHIFT * max(1.0, np.abs(lam).max())
        exact = v @ ((v.T @ gs) / (lam + shift))
        got = env.shifted_solve(bad, gs, env.choose(bad), SHIFT)
        _close(got, exact, 1e-7)
        # along the negative eigenvector the LU step goes uphill: direction shifts
        up = v[:, 0] * np.abs(gs).max()
        assert up @ -np.linalg.solve(bad, up) > 0
        exact_up = v @ ((v.T @ up) / (lam + shift))
        dz = direction(bad, up, np.inf, 64, env)
        _close(-dz, exact_up, 1e-7)
        assert up @ dz < 0
    # the step limit applies to it as to every direction
    limit = 0.5 * np.abs(exact_up).max()
    _close(direction(bad, up, limit, 64, env), -exact_up * 0.5, 1e-7)


def test_the_hold_spring_takes_the_wide_profile_or_the_dense_one(tmp_path_factory):
    """With the tip's hold spring on (a cap gripped), the C3 chain couples every ψ: the
    narrow profile does not hold the matrix, and the factorization that does agrees with
    the dense one."""
    arm = _load(tmp_path_factory, 16, "c3")
    env = arm.model.assembly.structure
    lib = native.kernel()
    fast = native.NativeFactor(lib, arm.model.n, env)
    for Hs, gs in _scaled_hessians(arm, hold=True)[:4]:
        assert not env.profiles[0].holds(Hs)
        profile = env.choose(Hs)
        assert profile is not env.profiles[0]
        exact = np.linalg.solve(Hs, gs)
        if profile is not None:
            _close(env.solve(Hs, gs), exact)
        _close(-fast.direction(Hs, gs), exact)
        assert fast.profile_used == (-1 if profile is None else env.profiles.index(profile))


def test_plate_interfaces_are_reordered_into_the_band(tmp_path_factory):
    """The 3D arm numbers its plates' coordinates after every module's: the envelope
    takes the reverse Cuthill–McKee order there, whose band is a few modules wide, and
    solves as the dense factorization does (at the rest shape and near it: a 3D arm of
    eight plate-joined modules has no stable loaded state the stability test accepts,
    with or without the envelope)."""
    arm = _load(tmp_path_factory, 8, "3d", interface="plate")
    env = arm.model.assembly.structure
    prof = env.profiles[-1]
    assert (prof.perm != np.arange(arm.model.n)).any()
    assert prof.band < arm.model.n / 3
    assert arm.model.assembly.engine.structure is env
    m = arm.model
    _, _, ss_l2, _ = m.problem._scaling
    rng = np.random.default_rng(2)
    p = arm.params({})
    solved = 0
    for x in (m.x_rest, m.x_rest + rng.normal(size=m.n) * 1e-4 * m.scale):
        _, g, H = m.assembly.engine.evaluate(x, p)
        Hs, gs = H * ss_l2, g * m.scale + rng.normal(size=m.n)
        assert env.choose(Hs) is prof                 # the plates: the wide profile
        # the stiff plate springs make this matrix ill-conditioned (~1e11): two backward
        # stable solves agree to the condition number times rounding, so they are held
        # to their residuals, each within rounding of the matrix's size
        banded_x, dense_x = env.solve(Hs, gs), cholesky_solve(Hs, gs)
        assert (banded_x is None) == (dense_x is None)  # the same Cholesky decision
        solved += banded_x is not None
        for x_ in (banded_x, dense_x) if banded_x is not None else ():
            assert np.linalg.norm(Hs @ x_ - gs) <= 1e-12 * np.linalg.norm(Hs, 2) * np.linalg.norm(x_)
        assert positive_definite(Hs, PD_TOL, 64, env) == positive_definite(Hs, PD_TOL, 64)
    assert solved


# ------------------------------------------------------------------ the two engines
def test_the_engines_take_the_same_newton_steps_on_long_arms(long_arm):
    """Newton from perturbed starts, the Python engine (its envelope through LAPACK)
    against the native one (its envelope loops): the same statuses, iterations and
    answers to 1e-9."""
    m = long_arm.model
    asm = m.assembly
    python = PythonEngine(asm.evaluate_python, structure=asm.structure)
    rng = np.random.default_rng(9)
    st = loaded_state(long_arm, {g: 0.3 for g in long_arm.group_names if not g.endswith("twist-")})
    import dataclasses
    for _ in range(2):
        start = st.x + rng.normal(size=m.n) * 0.01 * m.scale
        a = nw.newton(dataclasses.replace(m.problem, engine=python, _cache={}), start, st.params)
        b = nw.newton(dataclasses.replace(m.problem, engine=asm.engine, _cache={}), start, st.params)
        assert (a.status, a.iterations) == (b.status, b.iterations) and a.status == "ok"
        _close(b.x, a.x)
        assert a.iterations >= 2

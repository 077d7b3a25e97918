"""The engine seam (modarm/physics/engine/): one options object, one protocol, two engines.

The Python engine (loops around the CasADi pieces) and the native one (the same
algorithms in native.c) are run on the same inputs by the same parametrised tests and
held to each other (1e-9): energy, gradient and Hessian, Newton's iteration, a
simulator tick's quasi-static step, the dynamic step, the study's lock-step rows.  The
native engine exists for speed (a tick's first attempt in one C call); the Python one is
the reference and what runs where the native one cannot (an interpreted piece).
"""
from __future__ import annotations

import ast
import dataclasses
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from modarm.api import load_arm
from modarm.arm.loads import Loads
from modarm.arm.statics import loaded_state
from modarm.errors import ConfigError
from modarm.physics import newton as nw
from modarm.physics.engine import EngineOptions, native
from modarm.physics.engine.protocol import NewtonCode
from modarm.physics.engine.python import PythonEngine

ROOT = Path(__file__).resolve().parents[1]


# ------------------------------------------------------------------------ options
def test_only_the_options_module_reads_modarm_variables():
    """No module of modarm but engine/options.py reads a ``MODARM_`` variable from the
    environment (os.environ[...], .get, getenv, or `in os.environ`): options are read
    once at start-up and passed down."""
    readers = []
    for path in sorted((ROOT / "modarm").rglob("*.py")):
        rel = path.relative_to(ROOT).as_posix()
        tree = ast.parse(path.read_text(), rel)
        for node in ast.walk(tree):
            if isinstance(node, ast.Constant) and isinstance(node.value, str) \
                    and node.value.startswith("MODARM_"):
                parent_src = ast.get_source_segment(path.read_text(), node) or ""
                readers.append((rel, node.lineno, parent_src))
    outside = [r for r in readers if r[0] != "modarm/physics/engine/options.py"]
    assert outside == []


def test_a_planted_environment_read_is_caught(tmp_path):
    """The scan above finds a read written the usual way."""
    planted = 'import os\nLEVEL = os.environ.get("MODARM_JIT", "1")\n'
    tree = ast.parse(planted)
    found = [n.value for n in ast.walk(tree) if isinstance(n, ast.Constant)
             and isinstance(n.value, str) and n.value.startswith("MODARM_")]
    assert found == ["MODARM_JIT"]


def test_options_from_the_environment():
    o = EngineOptions.from_environment({"MODARM_ENGINE": "python", "MODARM_COMPILE": "wait",
                                        "MODARM_CACHE": "/tmp/x", "MODARM_THREADS": "3", "CC": "cc"})
    assert (o.kernel, o.compile, o.cache_dir, o.threads, o.compiler) == (
        "python", "wait", Path("/tmp/x"), 3, "cc")
    assert o.jit_dir == Path("/tmp/x/jit") and o.compile_jobs == 3 and not o.native
    d = EngineOptions.from_environment({})
    assert (d.kernel, d.compile, d.threads, d.compiler) == ("auto", "background", 0, "gcc")
    assert d.cache_dir == Path.home() / ".cache" / "modarm" and d.native
    # the names of earlier releases
    assert EngineOptions.from_environment({"MODARM_JIT": "0"}).compile == "off"
    assert EngineOptions.from_environment({"MODARM_NATIVE": "0"}).kernel == "python"
    with pytest.raises(ConfigError, match=r"^MODARM_COMPILE: unknown value 'later' \(known: "
                                          r"background, wait, off\)$"):
        EngineOptions.from_environment({"MODARM_COMPILE": "later"})
    with pytest.raises(ConfigError, match=r"^MODARM_THREADS: expected a whole number, got 'two'$"):
        EngineOptions.from_environment({"MODARM_THREADS": "two"})
    with pytest.raises(ConfigError, match=r"^kernel: unknown engine kernel 'gpu'"):
        EngineOptions(kernel="gpu")


# ------------------------------------------------------------------------ the struct lists
def test_the_ctypes_structs_are_generated_from_native_h_and_match_the_kernel():
    """native.h declares each struct once; native.py's ctypes mirrors are made from it and
    checked against the compiled kernel's own layout (modarm_layout)."""
    lists = native.struct_lists()
    assert set(lists) == {"asm_t", "newton_t", "follow_t", "dyn_parts_t", "dyn_t"}
    for c_name, fields in lists.items():
        cls = native._STRUCTS[c_name]
        assert [f[0] for f in cls._fields_] == [name for _, name, _ in fields]
    lib = native.kernel()
    assert lib is not None
    assert native.check_layout(lib) == []
    with pytest.raises(AttributeError):          # a misspelt field is an error, not a no-op
        native._Asm().n_sell = 3


def test_a_kernel_built_from_another_header_is_refused(tmp_path):
    """Two fields swapped in the header the C side was built from: the layout check
    names the struct, and such a kernel is not used."""
    import ctypes
    src = native.kernel_source().replace("F_I(n_sel) F_P(const int64_t *, sel_rows)",
                                         "F_P(const int64_t *, sel_rows) F_I(n_sel)", 1)
    assert src != native.kernel_source()
    (tmp_path / "k.c").write_text(src)
    subprocess.run(["gcc", "-O1", "-shared", "-fPIC", str(tmp_path / "k.c"), "-o",
                    str(tmp_path / "k.so"), "-lm"], check=True, capture_output=True)
    problems = native.check_layout(ctypes.CDLL(str(tmp_path / "k.so")))
    assert len(problems) == 1 and problems[0].startswith("asm_t: C fields ['n', 'sel_rows', 'n_sel',")


# ------------------------------------------------------------------------ the two engines
@pytest.fixture(scope="module", params=["c3", "3d"])
def arm(request):
    arm = load_arm(ROOT / "arms" / "cap_opener.yaml", model=request.param)
    assert arm.model.assembly.engine.name == "native", "the tests compile (MODARM_COMPILE=wait)"
    return arm


def _engines(arm):
    asm = arm.model.assembly
    return {"native": asm.engine, "python": PythonEngine(asm.evaluate_python)}


def _problem(arm, engine):
    return dataclasses.replace(arm.model.problem, engine=engine, _cache={})


def _states(arm, count=9, seed=3):
    """Solved states under several loads, and random states around them (strut contact
    on and off)."""
    rng = np.random.default_rng(seed)
    m = arm.model
    out = []
    for mpa in (0.0, 0.2, 0.4):
        st = loaded_state(arm, {g: mpa for g in arm.group_names}, Loads(torque_nmm=20.0 * mpa))
        out.append((st.x.copy(), st.params.copy()))
        for _ in range(count // 3):
            out.append((st.x + rng.normal(size=m.n) * 0.01 * m.scale, st.params.copy()))
    return out


def test_the_engines_evaluate_the_same_energy(arm):
    engines = _engines(arm)
    for x, p in _states(arm):
        (U0, G0, H0), (U1, G1, H1) = (engines[k].evaluate(x, p) for k in ("python", "native"))
        # the same operations in the same order but the energy's sum: a few units in the
        # last place at most
        assert U1 == pytest.approx(U0, rel=1e-13, abs=1e-12)
        np.testing.assert_allclose(G1, G0, rtol=0, atol=1e-12 * max(1.0, np.abs(G0).max()))
        np.testing.assert_allclose(H1, H0, rtol=0, atol=1e-12 * max(1.0, np.abs(H0).max()))


def test_the_engines_take_the_same_newton_steps(arm):
    engines = _engines(arm)
    m = arm.model
    rng = np.random.default_rng(7)
    runs = []
    solved = _states(arm, count=3)[::2]        # the solved states alone
    for x, p in solved + solved:
        start = x + rng.normal(size=m.n) * 0.01 * m.scale
        a, b = (nw.newton(_problem(arm, engines[k]), start, p) for k in ("python", "native"))
        assert (a.status, a.iterations, a.message) == (b.status, b.iterations, b.message)
        np.testing.assert_allclose(b.x, a.x, rtol=0, atol=1e-9)
        runs.append((a.status, a.iterations))
    assert sum(st == "ok" for st, _ in runs) >= len(runs) // 2
    assert sum(it for _, it in runs) >= 2 * len(runs)        # they iterated


def test_the_engines_stop_alike_on_a_nan(arm):
    """A NaN in the state is never a converged answer, in either engine."""
    st = loaded_state(arm, {g: 0.2 for g in arm.group_names})
    start = st.x.copy()
    start[3] = np.nan
    a, b = (nw.newton(_problem(arm, e), start, st.params) for e in _engines(arm).values())
    assert a.status == b.status == "failed"
    assert (a.iterations, a.message) == (b.iterations, b.message)


def test_the_engines_tell_a_minimum_from_a_saddle_alike():
    """The native engine tests a converged answer's Hessian itself (Cholesky of the
    scaled, shifted H); a minimum and a saddle are told apart as in Python."""
    arm = load_arm(ROOT / "arms" / "cap_opener.yaml")
    engines = _engines(arm)
    m = arm.model
    st = loaded_state(arm, {g: 0.3 for g in arm.group_names})
    rng = np.random.default_rng(5)
    found = {}
    for _ in range(80):
        start = st.x + rng.normal(size=m.n) * 0.25 * m.scale
        a = nw.newton(_problem(arm, engines["python"]), start, st.params)
        found.setdefault(a.status, a)
        if {"ok", "saddle"} <= set(found):
            break
    assert {"ok", "saddle"} <= set(found)
    for status in ("ok", "saddle"):
        run = engines["native"].newton(found[status].x, st.params, m.problem.settings)
        assert (run.code, run.iterations, run.positive_definite) == (NewtonCode.CONVERGED, 0, status == "ok")
        assert nw.newton(_problem(arm, engines["native"]), found[status].x, st.params).status == status


def test_the_native_engine_hands_an_indefinite_step_to_python(monkeypatch):
    """Where Newton's direction needs the Hessian's eigenvalues the C iteration stops
    (DIRECTION_IN_PYTHON) and the engine continues in Python from its state: the same
    answer as the Python engine throughout."""
    from modarm.physics.engine import python as py
    arm = load_arm(ROOT / "arms" / "cap_opener.yaml")
    engines = _engines(arm)
    m = arm.model
    st = loaded_state(arm, {g: 0.3 for g in arm.group_names})
    shifted = []
    real = py.direction

    def direction(Hs, gs, *args):
        shifted.append(not gs @ -py._solve(Hs, gs) < 0)
        return real(Hs, gs, *args)
    monkeypatch.setattr(py, "direction", direction)
    codes = []
    real_kernel = native.NativeAssembly.newton
    monkeypatch.setattr(native.NativeAssembly, "newton",
                        lambda self, *a: codes.append(real_kernel(self, *a).code) or real_kernel(self, *a))
    rng = np.random.default_rng(11)
    for _ in range(40):
        start = st.x + rng.normal(size=m.n) * 0.1 * m.scale
        shifted.clear()
        a = nw.newton(_problem(arm, engines["python"]), start, st.params)
        if any(shifted) and a.status == "ok":
            break
    else:
        pytest.fail("no start with an indefinite Newton matrix found")
    b = nw.newton(_problem(arm, engines["native"]), start, st.params)
    assert codes[-1] == NewtonCode.DIRECTION_IN_PYTHON
    assert (a.status, a.iterations) == (b.status, b.iterations)
    np.testing.assert_allclose(b.x, a.x, rtol=0, atol=1e-9)


def test_the_engines_take_the_same_quasi_static_steps(arm):
    """A simulator's ticks: a valve group filling (linear then quadratic guesses), a turn
    of the loads (no guess), a step too large for one attempt (the continuation takes
    over from it): the same guesses, iterations, tests and answers."""
    from modarm.arm import statics
    engines = _engines(arm)
    m = arm.model
    twist = [g for g in arm.group_names if g.endswith(".twist+")]
    path = [arm.params({g: v for g in twist}) for v in (0.1, 0.101, 0.102, 0.103)]
    path.append(arm.params({g: 0.1 for g in twist}))
    path.append(arm.params({g: 0.3 for g in arm.group_names}))
    start = statics.resting(arm)
    attempts = {k: [] for k in engines}
    states = {k: [start] for k in engines}
    for key, engine in engines.items():
        for p in path:
            st = states[key][-1]
            xs, ps = statics._history(st)
            attempts[key].append(engine.quasi_static_step(xs, ps, p, st.params + 1.0 * (p - st.params),
                                                          m.step_settings))
            states[key].append(statics.move_loads(arm, st, p))
    kinds = []
    for a, b in zip(attempts["python"], attempts["native"]):
        assert (a.run.code, a.run.iterations, a.admissible) == (b.run.code, b.run.iterations, b.admissible)
        assert (a.guess is None) == (b.guess is None)
        if a.guess is not None:
            np.testing.assert_allclose(b.guess, a.guess, rtol=0, atol=1e-12 * np.abs(a.guess).max())
        np.testing.assert_allclose(b.run.x, a.run.x, rtol=0, atol=1e-9)
        assert b.jump == pytest.approx(a.jump, rel=1e-9, abs=1e-12)
        kinds.append(a.guess is not None)
    if arm.family == "c3":     # (the 3D steps turn the tip's rotation reference as well)
        assert kinds[:3] == [False, True, True] and kinds[-2:] == [False, False]
    for a, b in zip(states["python"][1:], states["native"][1:]):
        # the native states came through the model's own problem (its native engine)
        np.testing.assert_allclose(b.x, a.x, rtol=0, atol=1e-9)


def test_the_engines_take_the_same_dynamic_steps():
    """The dynamic step in C against the Python step from the same states: a damped arm
    under a pressure step, contact on and off."""
    from modarm.arm.dynamics import ArmDynamics
    from modarm.physics.dynamics import DynamicState, VariationalIntegrator
    from modarm.physics.engine.python import PythonDynamics
    arm = load_arm(ROOT / "arms" / "cap_opener.yaml")
    dyn = ArmDynamics(arm)
    fast = dyn.integrator
    slow = VariationalIntegrator(arm.model, dyn.Mv, dyn.elements)
    slow._stepper = PythonDynamics(slow, arm.model.assembly.evaluate_python)
    assert fast.damped
    rest = loaded_state(arm, {g: 0.0 for g in arm.group_names})
    p = arm.params({g: 0.35 for g in arm.group_names}, Loads(torque_nmm=5.0))
    st = DynamicState(0.0, rest.x.copy(), np.zeros(arm.model.n))
    worst_x = worst_mu = 0.0
    for _ in range(40):
        a = slow.step(st, p, 0.002)
        fast._last = None                   # its geometry from the same state as the slow one's
        b = fast.step(st, p, 0.002)
        worst_x = max(worst_x, float(np.abs(b.x - a.x).max()))
        worst_mu = max(worst_mu, float(np.abs(b.mu - a.mu).max() / max(1.0, np.abs(a.mu).max())))
        st = a
    assert isinstance(fast._stepper, native.NativeDynamics)
    assert fast.iterations == slow.iterations
    assert float(np.abs(st.x - rest.x).max()) > 1.0     # it moved
    assert worst_x < 1e-9 and worst_mu < 1e-9


def test_the_engines_run_the_same_study(monkeypatch):
    """The study's lock-step Newton row by row in C against the mapped Python iteration:
    the same branches, end states and iterations."""
    from modarm.config.materials import default_materials
    from modarm.physics.newton import MappedFGH
    from modarm.study import StudyConfig, _mapped, run_study, study_energy
    cfg = StudyConfig(default_materials())
    energy = study_energy(cfg)
    assert _mapped(energy[0]).engine.name == "native"
    fast = run_study(cfg, energy=energy, check_3d=False)
    mapped = _mapped(energy[0])
    monkeypatch.setattr(mapped, "_engine", PythonEngine(nw.FGH(mapped.fgh), mapped))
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
    assert isinstance(MappedFGH(mapped.fgh).engine, PythonEngine)     # no native factory: Python


def test_an_interpreted_piece_or_the_python_kernel_gives_the_python_engine():
    import casadi as ca

    from modarm.physics.assembly import Assembly, Piece
    arm = load_arm(ROOT / "arms" / "cap_opener.yaml")
    A = arm.model.assembly
    assert native.engine_for(A).name == "native"
    B = Assembly(A.pieces, A.n, A.n_params, engine=EngineOptions(kernel="python"))
    assert native.engine_for(B).name == "python"
    pieces = list(A.pieces)
    chain = pieces[-1]
    q, p = ca.SX.sym("q", chain.fgh.size1_in(0)), ca.SX.sym("p", chain.fgh.size1_in(1))
    interpreted = ca.Function("chain_interpreted", [q, p], chain.fgh.call([q, p]))
    pieces[-1] = Piece(chain.name, interpreted, chain.energy, chain.coords, chain.params)
    C = Assembly(pieces, A.n, A.n_params)
    assert C.engine.name == "python"
    x, prm = arm.model.x_rest, arm.params({g: 0.2 for g in arm.group_names})
    np.testing.assert_allclose(C(x, prm)[1], A(x, prm)[1], rtol=0, atol=1e-9)


def test_the_3d_native_newton_retracts_the_strut_directions():
    arm3 = load_arm(ROOT / "arms" / "cap_opener.yaml", model="3d")
    m = arm3.model
    pb = m.problem
    assert pb.retract is not None and pb.retract.idx.shape == (24, 3)
    st = loaded_state(arm3, {g: 0.3 for g in arm3.group_names})
    rng = np.random.default_rng(8)
    start = st.x + rng.normal(size=m.n) * 0.01 * m.scale
    b = nw.newton(pb, start, st.params)
    assert b.status == "ok"
    np.testing.assert_allclose(np.linalg.norm(b.x[pb.retract.idx], axis=1), 1.0, rtol=0, atol=1e-12)


# ------------------------------------------------------------------------ first use
_FIRST_RUN = """
import sys, json
from modarm.physics.engine import cache, queue
from modarm.physics.engine.options import defaults
told = []
cache.notify_compilation(lambda msg, kind: told.append(kind))
import modarm
arm = modarm.load_arm(sys.argv[1])
r = modarm.solve(arm, {"torsion_1.twist+": 0.4})
print(json.dumps({"engine": arm.model.assembly.engine.name, "told": sorted(set(told)),
                  "rotation": r.tip.rotation_deg, "psi": r.psi_deg}))
if len(sys.argv) > 2:
    assert queue.wait_for_worker(defaults(), 300)
"""


def _first_run(tmp_path, policy, wait=False):
    import json
    import os
    env = {**os.environ, "MODARM_CACHE": str(tmp_path / "cache"), "MODARM_COMPILE": policy}
    out = subprocess.run([sys.executable, "-c", _FIRST_RUN, str(ROOT / "arms" / "cap_opener.yaml")]
                         + (["wait"] if wait else []), env=env, capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def built_cache(tmp_path_factory):
    """One cache compiled from empty as a user's first runs compile it: the first run
    interpreted while the background worker compiles, the second on what it compiled.
    The first-run test reads both runs; the four kinds of damage below each start from a
    copy of the cache (compiling it is most of their cost, made once)."""
    folder = tmp_path_factory.mktemp("built")
    first = _first_run(folder, "background", wait=True)
    second = _first_run(folder, "background")
    return folder, first, second


def test_a_first_run_uses_the_interpreter_while_the_worker_compiles(built_cache):
    """On a clean cache nothing waits for gcc: the first run is interpreted (the Python
    engine) and queues its Functions; a detached worker compiles them; the second run
    loads compiled code (the native engine) and reports the same numbers."""
    folder, first, second = built_cache
    assert first["engine"] == "python" and first["told"] == ["background"]
    jit = folder / "cache" / "jit"
    assert list((jit / "queue").iterdir()) == []
    libs = sorted(p.name for p in jit.glob("*.so"))
    assert any(n.startswith("modarm_native_") for n in libs) and len(libs) >= 8
    assert all((jit / (n + ".sum")).is_file() for n in libs)
    assert second["engine"] == "native" and second["told"] == []
    assert second["rotation"] == pytest.approx(first["rotation"], rel=1e-9)
    np.testing.assert_allclose(second["psi"], first["psi"], rtol=1e-9)


@pytest.mark.parametrize("damage", ["truncated", "garbled", "bit-flipped", "emptied"])
def test_a_damaged_shared_object_is_rebuilt_never_loaded(tmp_path, damage, built_cache):
    """A cached shared object that is not what was built (its size and SHA-256 are
    recorded) is never handed to the dynamic loader (which would crash the process): it
    is rebuilt with one line saying so, and the run succeeds with the same numbers."""
    import shutil
    folder, _, ok = built_cache
    shutil.copytree(folder / "cache", tmp_path / "cache", symlinks=True)
    jit = tmp_path / "cache" / "jit"
    victims = [p for p in jit.glob("c3_torsion_fgh_*.so")] + list(jit.glob("modarm_native_*.so"))
    assert len(victims) == 2
    for lib in victims:
        data = bytearray(lib.read_bytes())
        if damage == "truncated":
            data = data[: len(data) // 3]
        elif damage == "garbled":
            data[1000:5000] = bytes(range(256)) * 15 + bytes(160)
        elif damage == "bit-flipped":
            data[len(data) // 2] ^= 0x10
        else:
            data = bytearray()
        lib.write_bytes(bytes(data))
    again = _first_run(tmp_path, "wait")
    assert "rebuild" in again["told"] and again["engine"] == "native"
    assert again["rotation"] == pytest.approx(ok["rotation"], rel=1e-12)
    from modarm.physics.engine.cache import verified
    assert all(verified(lib) for lib in victims)


# ------------------------------------------------------------------ first compile in parallel
def _queue_cold_cache(jit, count=4):
    """``count`` small Functions queued for the worker in an empty cache folder."""
    import casadi as ca
    from modarm.physics.engine import queue
    x = ca.SX.sym("x", 3)
    fns = []
    for k in range(count):
        fn = ca.Function(f"cold_{k}", [x], [ca.sin((k + 1) * x) * ca.sumsqr(x) + k])
        assert queue._write_atomically(queue.queue_dir(jit) / f"cold_{k}.so.casadi", fn.serialize())
        fns.append(fn)
    return fns


def _compiler_wrapper(tmp_path, log):
    """A C compiler that logs when each of its runs starts and ends (and is slow enough
    to be caught running beside another), then runs gcc."""
    cc = tmp_path / "cc-logged"
    cc.write_text(f"#!/bin/sh\necho start $(date +%s.%N) >> {log}\nsleep 0.3\ngcc \"$@\"\n"
                  f"status=$?\necho end $(date +%s.%N) >> {log}\nexit $status\n")
    cc.chmod(0o755)
    return cc


def _most_at_once(log) -> int:
    events = sorted((float(t), 1 if kind == "start" else -1)
                    for kind, t in (line.split() for line in log.read_text().splitlines()))
    running = most = 0
    for _, step in events:
        running += step
        most = max(most, running)
    return most


def test_a_cold_cache_compiles_more_than_one_function_at_a_time(tmp_path):
    """The background worker compiles a cold cache's queue with as many gcc processes at
    once as its jobs allow (two here, as on a 2-core machine), and what it compiles gives
    the interpreted Functions' numbers."""
    import casadi as ca
    from modarm.physics.engine import build, worker
    jit, log = tmp_path / "jit", tmp_path / "cc.log"
    fns = _queue_cold_cache(jit)
    budget = build.MemoryBudget(1 << 40)
    assert worker.run(jit, 2, str(_compiler_wrapper(tmp_path, log)), budget) == 4
    assert _most_at_once(log) == 2 and budget.peak_running == 2
    assert log.read_text().count("start") == 4
    for fn in fns:
        lib = jit / f"{fn.name()}.so"
        assert build.verified(lib) is True
        compiled = ca.external(fn.name(), str(lib))
        for v in ([0.1, -0.7, 2.0], [3.0, 0.0, -1.5]):
            assert float(compiled(v)[0]) == pytest.approx(float(fn(v)[0]), rel=1e-15, abs=1e-15)


def test_the_worker_compiles_within_its_memory_budget(tmp_path):
    """A budget that fits one compilation's expected memory: the same queue is compiled
    one gcc at a time (a 3D module's Function takes gcc most of a gigabyte: two at once
    on a small machine would swap), and completely."""
    from modarm.physics.engine import build, worker
    jit, log = tmp_path / "jit", tmp_path / "cc.log"
    _queue_cold_cache(jit, 3)
    budget = build.MemoryBudget(build.COMPILER_BASE_BYTES)
    assert worker.run(jit, 2, str(_compiler_wrapper(tmp_path, log)), budget) == 3
    assert _most_at_once(log) == 1 and budget.peak_running == 1
    assert all(build.verified(jit / f"cold_{k}.so") for k in range(3))
    # the estimate grows with the generated source: a larger file needs more
    small, large = tmp_path / "s.c", tmp_path / "l.c"
    small.write_text("x" * 1000)
    large.write_text("x" * 100000)
    assert build.compiler_memory(large) - build.compiler_memory(small) == \
        build.COMPILER_BYTES_PER_SOURCE_BYTE * 99000


def test_the_build_folders_of_killed_compilations_are_swept_and_live_ones_kept(tmp_path):
    """A compilation killed in its temporary folder (Ctrl-C during a first run) leaves
    ``.build-*`` with its C file behind: the worker removes those older than any
    compilation can run, and leaves a folder in use, the cache's libraries and anything
    not named as a build folder alone."""
    import os
    import time
    from modarm.physics.engine import build, worker
    jit = tmp_path / "jit"
    old, live = jit / ".build-killed", jit / ".build-running"
    for d in (old, live):
        d.mkdir(parents=True)
        (d / "f.c").write_text("int f(void) { return 0; }\n")
    (jit / "kept.so").write_text("a library")
    (jit / "build-notes").mkdir()
    then = time.time() - build.STALE_BUILD_S - 60
    for path in (old / "f.c", old):
        os.utime(path, (then, then))
    # a folder whose own time is old but that holds a file written just now is in use
    os.utime(live, (then, then))
    assert build.sweep_stale_builds(jit) == 1
    assert not old.exists() and (live / "f.c").exists()
    assert (jit / "kept.so").exists() and (jit / "build-notes").is_dir()
    # the worker sweeps when it takes the folder, with nothing queued
    os.utime(live / "f.c", (then, then))
    assert worker.run(jit, 1, "gcc", build.MemoryBudget(1 << 30)) == 0
    assert not live.exists()
    assert build.sweep_stale_builds(tmp_path / "absent") == 0


# ------------------------------------------------------------------ set-up cost
@pytest.mark.parametrize("seed", range(3))
def test_unique_is_numpys(seed):
    """The set-up's distinct values are ``np.unique``'s: the same values, order and
    dtype, for integers, floats with NaNs, 2-D input and nothing."""
    from modarm.physics.engine.arrays import unique
    rng = np.random.default_rng(seed)
    cases = [np.zeros(0, np.int64), np.array([3, 3, 3]), rng.integers(-5, 50, 200),
             rng.integers(0, 9, (7, 4)), np.array([np.nan, 1.0, np.nan, 0.5, 1.0]),
             np.full(4, np.nan)]
    for a in cases:
        want, got = np.unique(a), unique(a)
        assert got.dtype == want.dtype and got.shape == want.shape
        assert np.array_equal(got, want, equal_nan=True)


def test_building_and_solving_an_arm_leaves_numpys_masked_arrays_unimported():
    """``np.unique`` imports ``numpy.ma`` on first use, a share of every command's start
    that no modarm command needs: an arm built, solved and run in a fresh process never
    imports it."""
    code = ("import sys, modarm\n"
            "from modarm.arm.statics import loaded_state\n"
            f"arm = modarm.load_arm({str(ROOT / 'arms' / 'cap_opener.yaml')!r})\n"
            "loaded_state(arm, {'torsion_1.twist+': 0.3})\n"
            "print('numpy.ma' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip().splitlines()[-1] == "False", out.stdout + out.stderr

"""The simulated arm as a :class:`~modarm.run.backend.Backend`: valves, muscles, a bottle cap.

Pneumatics (assumptions, not measured on the paper's rig)
---------------------------------------------------------
Each valve is a 3/2 normally-closed solenoid valve: energised it connects its
muscles to the regulated supply, vented to the exhaust.  The muscle pressure
follows a first-order lag towards the target, exactly integrated between calls
(so the answer does not depend on the tick rate)::

    p(t) = target + (p(t_last) - target) * exp(-(t - t_last) / tau)

with ``tau = FILL_TAU_S`` (0.08 s) when filling and ``VENT_TAU_S`` (0.06 s) when
venting: thin McKibben muscles of a few cm³ behind a 1–2 mm orifice reach ~95 %
within 0.2–0.25 s, which is what lets the paper's 0.5 s steps finish.  The arm is
quasi-static: at every tick the equilibrium is solved again, warm-started from the
last one (``Arm.solve``).

The bottle cap (:class:`BottleCap`)
-----------------------------------
* The hand is *at the cap* while the lift module (the first ``contraction``-type
  module unless named) is at least ``reach_ratio`` (0.8) of its rest height, i.e.
  the arm is down; lifted it is far above (~20 mm of ~118 mm at 0.4 MPa).  The
  cap's height is thus the tip height with the lift module relaxed: a hand that
  goes down always meets it (the fingers are 40 mm long and compliant).
* At the cap the gripper is solved with ``hand.object_diameter_mm = diameter_mm``;
  it *holds* the cap while its grip force is > 0.
* Held, the cap is a Coulomb element.  Sticking is a stiff torsional spring
  (``hold_stiffness`` 1e5 N·mm/rad) at the held angle; when its reaction torque
  exceeds the smaller of the cap's thread torque and the gripper's friction limit
  (``max_torque_nmm``), the contact slips: the arm is solved with that torque
  resisting the motion and no spring.  If the thread is the weaker one the cap
  turns with the hand, else the fingers slide on the cap.
* After ``release_deg`` of total cap rotation the thread is free (no torque);
  lifting the arm while holding it then removes the cap (``removed``,
  ``removed_at_s``).  Lifting while holding a cap still on its thread pulls the
  fingers off it.
"""
from __future__ import annotations

import math
import time
from collections import defaultdict
from dataclasses import dataclass, field
from typing import Mapping

import numpy as np

from modarm.errors import ConfigError, HardwareError, SolverError
from modarm.composer import arm_geometry
from modarm.run.backend import RunSink, ValveCommand, ValveSpec

#: muscle filling time constant through an energised valve, s (an assumption)
FILL_TAU_S = 0.08
#: muscle venting time constant through the exhaust, s (an assumption)
VENT_TAU_S = 0.06
#: stiffness of a sticking contact between hand and cap, N·mm/rad
HOLD_STIFFNESS = 1e5


@dataclass
class BottleCap:
    """A screw cap the hand can grip and turn (see the module docstring).

    Parameters
    ----------
    diameter_mm : float, mm
        Diameter the fingers close on.
    torque_nmm : float, N·mm
        Coulomb torque of the thread (resists the turn, either way).
    release_deg : float, deg
        Total rotation after which the thread lets the cap go.
    reach_ratio : float
        The hand is at the cap while the lift module is at least this fraction of
        its rest height.
    lift_module : str, optional
        Module whose height decides; default the first ``contraction`` module.
    """

    diameter_mm: float
    torque_nmm: float
    release_deg: float
    reach_ratio: float = 0.8
    lift_module: str | None = None
    hold_stiffness: float = HOLD_STIFFNESS
    # state
    rotation_deg: float = 0.0
    held: bool = False
    hold_angle_deg: float = 0.0
    removed: bool = False
    removed_at_s: float | None = None
    slipping: str = field(default="")
    slip_sign: float = 0.0

    @classmethod
    def from_spec(cls, spec) -> "BottleCap":
        return cls(spec.diameter_mm, spec.torque_nmm, spec.release_deg, spec.reach_ratio,
                   spec.lift_module)

    @property
    def free(self) -> bool:
        """The thread has let go."""
        return self.rotation_deg >= self.release_deg

    def as_dict(self) -> dict:
        return {"removed": self.removed, "removed_at_s": self.removed_at_s,
                "rotation_deg": self.rotation_deg, "held": self.held}


class _Valve:
    """Muscle pressure behind one 3/2 valve: exact first-order lag."""

    def __init__(self) -> None:
        self.p, self.target, self.t = 0.0, 0.0, 0.0

    def at(self, t_s: float) -> float:
        dt = t_s - self.t
        if dt > 0:
            tau = FILL_TAU_S if self.target > self.p else VENT_TAU_S
            self.p = self.target + (self.p - self.target) * math.exp(-dt / tau)
            self.t = t_s
        return self.p


class SimBackend:
    """The arm model behind simulated valves (a :class:`~modarm.run.backend.Backend`).

    Parameters
    ----------
    arm : modarm.composer.Arm
    loaded_arm : LoadedArm
        For the valve → group map.
    task : BottleCap, optional
    tick_hz : float, Hz
        Informational (the sequencer decides the ticks).
    geometry : bool
        Put the stacked world geometry in the states (for the rerun sink).
    geometry_hz : float, Hz
        ... at most this often (the rerun sink draws 3D at 25 Hz by default).
    """

    def __init__(self, arm, loaded_arm, task: BottleCap | None = None, tick_hz: float = 100.0,
                 geometry: bool = True, geometry_hz: float = 25.0) -> None:
        self.arm, self.loaded, self.task, self.tick_hz = arm, loaded_arm, task, tick_hz
        self.geometry, self.geometry_hz = geometry, geometry_hz
        self._next_geometry_s = 0.0
        self.valves: dict[str, _Valve] = {}
        self.specs: dict[str, ValveSpec] = {}
        self.supply_mpa = 0.0
        self.log: RunSink | None = None
        self.timings: dict[str, float] = defaultdict(float)
        self.solves = 0
        self.last = None
        self._open = False
        self._lift_index: int | None = None
        self._lift_rest_mm = 0.0
        self._hand_index: int | None = None

    # ------------------------------------------------------------------ Backend
    def open(self, valves: tuple[ValveSpec, ...], supply_mpa: float, log: RunSink) -> None:
        self.specs = {v.valve: v for v in valves}
        self.valves = {v.valve: _Valve() for v in valves}
        self.supply_mpa, self.log = float(supply_mpa), log
        self._next_geometry_s = 0.0
        self.arm.reset()
        self.last = self._solve({})
        if self.task is not None:
            self._task_modules()
            self._lift_rest_mm = self.last.height_mm[self._lift_index]
        self._open = True
        log.message(0.0, f"simulated arm: {len(self.arm.modules)} modules, {len(valves)} valves "
                    f"vented (fill τ {FILL_TAU_S} s, vent τ {VENT_TAU_S} s)")

    def apply(self, t_s: float, commands: Mapping[str, ValveCommand]) -> None:
        if not self._open:
            raise HardwareError("simulated backend used before open()")
        for vid, cmd in commands.items():
            if vid not in self.valves:
                raise ConfigError(f"unknown valve '{vid}' (known: {', '.join(self.valves)})")
            limit = self.specs[vid].limit_mpa
            if cmd.pressure_mpa > limit + 1e-9:
                raise ConfigError(f"valve {vid}: {cmd.pressure_mpa} MPa is above its limit "
                                  f"{limit} MPa")
            v = self.valves[vid]
            v.at(t_s)
            v.target = float(cmd.pressure_mpa) if cmd.energised else 0.0

    def advance(self, t_s: float) -> Mapping[str, object]:
        if not self._open:
            raise HardwareError("simulated backend used before open()")
        t0 = time.perf_counter()
        valve_p = {vid: v.at(t_s) for vid, v in self.valves.items()}
        groups = {g: valve_p[vid] for g, vid in self.loaded.group_valve.items() if vid in valve_p}
        self.timings["pneumatics"] += time.perf_counter() - t0
        state = self._step_task(t_s, groups) if self.task is not None else self._solve(groups)
        self.last = state
        t1 = time.perf_counter()
        out = self._telemetry(t_s, state, valve_p, groups)
        self.timings["telemetry"] += time.perf_counter() - t1
        return out

    def vent_all(self) -> bool:
        for v in self.valves.values():
            v.at(v.t)
            v.target = 0.0
        return True

    def close(self) -> None:
        self.vent_all()
        self._open = False

    # -------------------------------------------------------------------- model
    def _solve(self, groups: Mapping[str, float], **kw):
        t0 = time.perf_counter()
        try:
            return self.arm.solve(self.arm.params(groups, **kw))
        finally:
            self.timings["solve"] += time.perf_counter() - t0
            self.solves += 1

    def _task_modules(self) -> None:
        names = [m.name for m in self.arm.modules]
        cap = self.task
        if cap.lift_module is not None:
            self._lift_index = names.index(cap.lift_module)
        else:
            kinds = [getattr(m, "type_name", "") for m in self.arm.modules]
            if "contraction" not in kinds:
                raise ConfigError("the bottle cap task needs a lift module: name it with "
                                  "task.bottle_cap.lift_module")
            self._lift_index = kinds.index("contraction")
        hands = [i for i, m in enumerate(self.arm.modules) if "object_diameter_mm"
                 in getattr(m, "extra_parameters", {})]
        if not hands:
            raise ConfigError("the bottle cap task needs a gripper module (object_diameter_mm)")
        self._hand_index = hands[-1]
        self._hand_key = f"{self.arm.modules[self._hand_index].name}.object_diameter_mm"

    def _step_task(self, t_s: float, groups: Mapping[str, float]):
        cap = self.task
        t0 = time.perf_counter()
        at_cap = self.last.height_mm[self._lift_index] >= cap.reach_ratio * self._lift_rest_mm
        if cap.held and not at_cap:
            if cap.free:
                if not cap.removed:
                    cap.removed, cap.removed_at_s = True, t_s
                    self.log.message(t_s, f"cap removed after {cap.rotation_deg:.0f} deg")
            else:
                cap.held = False  # the thread holds the cap down: the fingers slide off
        in_hand = at_cap or (cap.removed and cap.held)
        extra = {self._hand_key: cap.diameter_mm} if in_hand else {}
        self.timings["task"] += time.perf_counter() - t0
        if not cap.held or cap.removed:
            state = self._solve(groups, extra=extra)
            grip = state.outputs[self._hand_index]["grip_force_n"]
            if not cap.removed and at_cap and grip > 0 and not cap.held:
                cap.held, cap.hold_angle_deg = True, state.tip_rotation_deg
            elif cap.held and grip <= 0:
                cap.held = False
            return state
        # Held on its thread: stick, or slip at the weaker of thread and fingers.
        thread = 0.0 if cap.free else cap.torque_nmm
        if cap.slipping:
            # it slipped last tick: most likely it still does, which one solve confirms
            slip = self._slip(cap, groups, extra, thread, cap.slip_sign)
            if slip is not None:
                return slip
        state = self._solve(groups, extra=extra, hold_stiffness=cap.hold_stiffness,
                            hold_angle_deg=cap.hold_angle_deg)
        out = state.outputs[self._hand_index]
        if out["grip_force_n"] <= 0:
            cap.held = False
            return self._solve(groups, extra=extra)
        reaction = cap.hold_stiffness * math.radians(cap.hold_angle_deg - state.tip_rotation_deg)
        if abs(reaction) <= min(thread, out["max_torque_nmm"]):
            cap.slipping = ""
            return state
        return self._slip(cap, groups, extra, thread, math.copysign(1.0, reaction)) or state

    def _slip(self, cap, groups, extra, thread: float, sign: float):
        """Solve the held cap slipping with the resisting torque ``sign`` × limit; None
        when the arm would not move against it (the contact sticks)."""
        grip_limit = self.last.outputs[self._hand_index]["max_torque_nmm"]
        limit = min(thread, grip_limit)
        slip = self._solve(groups, extra=extra, torque_nmm=sign * limit)
        out = slip.outputs[self._hand_index]
        moved = slip.tip_rotation_deg - cap.hold_angle_deg
        if moved * sign >= 0 or out["grip_force_n"] <= 0:
            cap.slipping = ""
            return None
        cap.slipping = "cap" if thread <= out["max_torque_nmm"] else "fingers"
        cap.slip_sign = sign
        if cap.slipping == "cap":
            cap.rotation_deg += moved
        cap.hold_angle_deg = slip.tip_rotation_deg
        return slip

    # ---------------------------------------------------------------- telemetry
    def _telemetry(self, t_s: float, state, valve_p: Mapping[str, float],
                   groups: Mapping[str, float]) -> dict:
        out: dict[str, object] = {
            "pressures_mpa": dict(valve_p),
            "modules": [{"name": m.name, "psi_deg": float(p), "height_mm": float(h)}
                        for m, p, h in zip(self.arm.modules, state.psi_deg, state.height_mm)],
            "tip_rotation_deg": float(state.tip_rotation_deg),
            "tip_position_mm": np.asarray(state.tip_position_mm, dtype=float),
        }
        if self.task is not None:
            out["cap_angle_deg"] = self.task.rotation_deg
            out["grip_force_n"] = float(state.outputs[self._hand_index]["grip_force_n"])
            out["cap"] = self.task.as_dict()
        # the 3D drawing only at geometry_hz: the sink would decimate it anyway
        if self.geometry and t_s >= self._next_geometry_s - 1e-9:
            out["geometry"] = arm_geometry(self.arm, state, groups)
            self._next_geometry_s = t_s + 1.0 / self.geometry_hz
        return out


# ------------------------------------------------------------------ calibration

def calibrate_cap_torque(arm, loss_deg: float = 20.0, pressure_mpa: float = 0.4,
                         tol_deg: float = 0.05) -> tuple[float, list[float]]:
    """Cap torque (N·mm) under which each torsion module twists ``loss_deg`` less.

    The arm is twisted from ``twist-`` to ``twist+`` at ``pressure_mpa`` (as in the
    cap cycle); the twist is then solved again with a tip torque resisting it, and
    the torque is bisected until the mean loss of the torsion modules is ``loss_deg``.

    Returns
    -------
    (torque_nmm, losses_deg) : float, list of float
        The torque and each torsion module's loss under it (deg).
    """
    plus = [g for g in arm.group_names if g.endswith(".twist+")]
    minus = [g for g in arm.group_names if g.endswith(".twist-")]
    if not plus:
        raise ConfigError("calibrate_cap_torque needs torsion modules (groups 'twist+')")
    torsion = [i for i, m in enumerate(arm.modules) if f"{m.name}.twist+" in plus]
    neg = {g: pressure_mpa for g in minus}
    pos = {g: pressure_mpa for g in plus}
    arm.reset()
    arm.solve(arm.params(neg))
    free = arm.solve(arm.params(pos))   # the twist of the cap cycle, unloaded

    def losses(torque: float) -> list[float]:
        try:
            st = arm.solve(arm.params(pos, torque_nmm=-torque), start=free)
        except SolverError:  # past what the arm can hold at all: more than any loss
            return [math.inf] * len(torsion)
        return [free.psi_deg[i] - st.psi_deg[i] for i in torsion]

    lo, hi = 0.0, 50.0
    while np.mean(losses(hi)) < loss_deg:
        lo, hi = hi, hi * 2
        if hi > 1e5:
            raise ConfigError(f"no tip torque below 1e5 N·mm takes {loss_deg} deg off the twist")
    while True:
        mid = 0.5 * (lo + hi)
        got = losses(mid)
        if abs(np.mean(got) - loss_deg) < tol_deg or hi - lo < 1e-3:
            arm.reset()
            return mid, got
        lo, hi = (mid, hi) if np.mean(got) < loss_deg else (lo, mid)


def calibrate_release_deg(loaded_sequence, arm, cycles_worth: float = 3.5) -> tuple[float, list[float]]:
    """Release angle (deg) = ``cycles_worth`` cycles of cap rotation of this sequence.

    Runs the sequence in fast mode with a cap that never releases and returns
    ``cycles_worth`` times the mean cap rotation per cycle, with the rotations.
    """
    from modarm.config.sequence import valve_specs
    from modarm.run.runlog import RunLog
    from modarm.run.sequencer import Sequencer
    spec = loaded_sequence.task.bottle_cap
    cap = BottleCap.from_spec(spec)
    cap.release_deg = math.inf
    log = RunLog()
    backend = SimBackend(arm, loaded_sequence.arm, cap, geometry=False)
    Sequencer(loaded_sequence.plan, backend, [log], "fast", valves=valve_specs(loaded_sequence.arm),
              supply_mpa=loaded_sequence.arm.spec.supply_mpa).run()
    per_cycle = [c["cap_rotation_deg"] for c in log.cycles() if c["cap_rotation_deg"] is not None]
    return cycles_worth * float(np.mean(per_cycle)), per_cycle

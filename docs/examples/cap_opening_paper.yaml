# The cap opening of sequences/cap_opening.yaml on the `paper` presets (docs/experiments.md):
# cap torque and release angle recalibrated for that arm (calibrate_cap_torque: 459 N·mm;
# calibrate_release_deg: 3.5 cycles = 558 deg).
# The paper's bottle-cap removal (Kobayashi et al., §III-B, Fig. 13).
# Start (before Fig. 13(a)): both torsion modules twisted negatively (V2) and the arm
# lifted (V3: Module II contracted), hand open above the cap.  One 3.5 s cycle:
# arm down 0.5 s, grip 1.0 s, twist 0.5 s, release 0.5 s, lift 0.5 s, twist back 0.5 s;
# four cycles, then arm down, grip and lift without releasing: the cap comes off.
arm: cap_opener_paper.yaml     # relative to this file; `modarm run ARM SEQ` overrides
description: bottle cap removal, 4 turns then lift with the cap
initial: {V2: on, V3: on}        # at t = 0; every other valve vented
settle_s: 1.0                    # the initial state is held this long before the first step
task:                            # simulated environment (sim backend only)
  bottle_cap:
    diameter_mm: 40              # a wide-neck cap: the hand (48 mm open) holds 461 N·mm on it
    # calibrate_cap_torque(arm, loss_deg=20) = 460.9 N·mm: each torsion module twists
    # 20 deg less under it (20.3, 19.7 deg) at 0.4 MPa.
    torque_nmm: 459
    # 3.5 cycles' worth of cap rotation with the defaults (calibrate_release_deg), so
    # that the cap comes off in the fourth cycle as in the paper: a choice, not a result.
    release_deg: 558
steps:
  - name: cycle
    repeat: 4
    steps:
      - {name: arm down,   duration_s: 0.5, valves: {V3: off}}
      - {name: grip,       duration_s: 1.0, valves: {V4: on}}
      - {name: twist,      duration_s: 0.5, valves: {V1: on, V2: off}}
      - {name: release,    duration_s: 0.5, valves: {V4: off}}
      - {name: lift,       duration_s: 0.5, valves: {V3: on}}
      - {name: twist back, duration_s: 0.5, valves: {V1: off, V2: on}}
  - {name: arm down,      duration_s: 0.5, valves: {V3: off}}
  - {name: grip,          duration_s: 1.0, valves: {V4: on}}
  - {name: lift with cap, duration_s: 1.0, valves: {V3: on}}

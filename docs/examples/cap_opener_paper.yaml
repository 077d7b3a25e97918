# The cap opener on the `paper` materials presets (docs/experiments.md): the torsion
# modules on `paper` (thread scale fitted to Fig. 11), the passive modules on
# `paper_passive` (plus a FITTED torsional stiffness). Otherwise arms/cap_opener.yaml.
# The paper's tensegrity arm (§III): two torsion modules (Module I), a contraction
# module (Module II) and a gripper (Module III), hanging from a fixed base.
name: cap_opener_paper
description: Kobayashi et al. bottle-cap opener, 4 modules, 339 g
mounting: hanging            # hanging | standing
base: free                   # free (holds the bottom triangle in place, not its size) | plate
supply_mpa: 0.4              # regulated supply, MPa
payload_g: 0                 # mass hanging from the tip besides the modules, g
materials: paper              # packaged preset (modarm/data/materials_paper.yaml)
modules:                     # base to tip
  - {name: torsion_1, type: torsion}
  - {name: torsion_2, type: torsion}
  - {name: lift, type: contraction, materials: paper_passive}
  - name: hand
    type: gripper
    materials: paper_passive
    params: {finger_length_mm: 40, finger_bend_deg: 90, finger_stiffness_n_per_mm: 8.0, friction: 1.5}
interfaces: [vertex, vertex, vertex]   # between consecutive modules: vertex | plate
valves:                      # valve id -> the groups it feeds; hardware channel; limit
  V1: {groups: [torsion_1.twist+, torsion_2.twist+], channel: 2, limit_mpa: 0.4}
  V2: {groups: [torsion_1.twist-, torsion_2.twist-], channel: 3, limit_mpa: 0.4}
  V3: {groups: [lift.contract], channel: 4, limit_mpa: 0.4}
  V4: {groups: [hand.grip], channel: 5, limit_mpa: 0.4}
hardware:                    # used only with --backend serial
  protocol: firmata          # firmata | modarm
  port: /dev/ttyACM0         # any pyserial URL; --port overrides
  baud: 57600

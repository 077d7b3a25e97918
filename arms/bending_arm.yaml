# A steerable arm: a torsion module, a bending module and a gripper, hanging from a
# fixed base.  The bending module (modules/bending.py) exists only in the 3D model: this
# arm is built in 3D by default.  Its three groups a, b, c (120° apart) sit on
# proportional valves, so a sequence can set any pressure up to the limit and steer the
# bending plane (sequences/bend_circle.yaml sweeps the tip around a circle).
name: bending_arm
description: torsion + bending + gripper, hanging; proportional valves steer the bend
mounting: hanging
base: free
supply_mpa: 0.4
payload_g: 0
modules:                     # base to tip
  - {name: twist, type: torsion}
  - {name: bend, type: bending}
  - name: hand
    type: gripper
    params: {finger_length_mm: 40, finger_bend_deg: 90, finger_stiffness_n_per_mm: 8.0, friction: 1.5}
interfaces: [vertex, vertex]
valves:
  V1: {groups: [twist.twist+], channel: 2, limit_mpa: 0.4}
  V2: {groups: [twist.twist-], channel: 3, limit_mpa: 0.4}
  Va: {groups: [bend.a], channel: 4, limit_mpa: 0.4, proportional: true}
  Vb: {groups: [bend.b], channel: 5, limit_mpa: 0.4, proportional: true}
  Vc: {groups: [bend.c], channel: 6, limit_mpa: 0.4, proportional: true}
  V4: {groups: [hand.grip], channel: 7, limit_mpa: 0.4}
hardware:                    # used only with --backend serial
  protocol: modarm           # proportional set-points need modarm's line protocol
  port: /dev/ttyACM0
  baud: 115200

# The paper's cap opener (arms/cap_opener.yaml) with proportional valves on the torsion
# modules and sensors for closed-loop control (docs/control.md): a tip IMU and a
# pressure sensor on every valve.  The noise, bias and latency figures are those of a
# hobby-grade IMU (an assumption: replace them by your sensor's datasheet).  V1 and V2
# sit on channels 9 and 10, PWM pins on an Uno, so that the same file drives a Firmata
# board too (docs/hardware.md).
name: cap_opener_sensed
description: Kobayashi et al. bottle-cap opener, proportional torsion valves, tip IMU, pressure sensors
mounting: hanging
base: free
supply_mpa: 0.4
payload_g: 0
modules:
  - {name: torsion_1, type: torsion}
  - {name: torsion_2, type: torsion}
  - {name: lift, type: contraction}
  - name: hand
    type: gripper
    params: {finger_length_mm: 40, finger_bend_deg: 90, finger_stiffness_n_per_mm: 8.0, friction: 1.5}
interfaces: [vertex, vertex, vertex]
valves:
  V1: {groups: [torsion_1.twist+, torsion_2.twist+], channel: 9, limit_mpa: 0.4, proportional: true}
  V2: {groups: [torsion_1.twist-, torsion_2.twist-], channel: 10, limit_mpa: 0.4, proportional: true}
  V3: {groups: [lift.contract], channel: 4, limit_mpa: 0.4}
  V4: {groups: [hand.grip], channel: 5, limit_mpa: 0.4}
sensors:                     # name -> type and placement (docs/control.md)
  tip_imu: {type: imu, at: tip, rate_hz: 100, noise: 0.5, latency_ms: 10}   # noise in deg
  p1: {type: pressure, valve: V1, rate_hz: 100, noise: 0.002}               # MPa
  p2: {type: pressure, valve: V2, rate_hz: 100, noise: 0.002}
hardware:
  protocol: modarm
  port: /dev/ttyACM0
  baud: 115200

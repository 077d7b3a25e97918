# Sweep the bending arm's tip around a circle: the three bending groups (120° apart)
# get p_k = 0.2 (1 + cos(θ − k·120°)) MPa (their sum stays 0.6 MPa, the bend about the
# same size), θ in 24 steps of 15°, 0.25 s each; two turns (the first settles in).
arm: ../arms/bending_arm.yaml
description: the tip sweeps a circle (two turns)
initial: {Va: 0.4, Vb: 0.1, Vc: 0.1}
settle_s: 1.0
steps:
  - name: turn
    repeat: 2
    steps:
      - {name: 'theta  15', duration_s: 0.25, valves: {Va: 0.3932, Vb: 0.1482, Vc: 0.0586}}
      - {name: 'theta  30', duration_s: 0.25, valves: {Va: 0.3732, Vb: 0.2, Vc: 0.0268}}
      - {name: 'theta  45', duration_s: 0.25, valves: {Va: 0.3414, Vb: 0.2518, Vc: 0.0068}}
      - {name: 'theta  60', duration_s: 0.25, valves: {Va: 0.3, Vb: 0.3, Vc: 0.0}}
      - {name: 'theta  75', duration_s: 0.25, valves: {Va: 0.2518, Vb: 0.3414, Vc: 0.0068}}
      - {name: 'theta  90', duration_s: 0.25, valves: {Va: 0.2, Vb: 0.3732, Vc: 0.0268}}
      - {name: 'theta 105', duration_s: 0.25, valves: {Va: 0.1482, Vb: 0.3932, Vc: 0.0586}}
      - {name: 'theta 120', duration_s: 0.25, valves: {Va: 0.1, Vb: 0.4, Vc: 0.1}}
      - {name: 'theta 135', duration_s: 0.25, valves: {Va: 0.0586, Vb: 0.3932, Vc: 0.1482}}
      - {name: 'theta 150', duration_s: 0.25, valves: {Va: 0.0268, Vb: 0.3732, Vc: 0.2}}
      - {name: 'theta 165', duration_s: 0.25, valves: {Va: 0.0068, Vb: 0.3414, Vc: 0.2518}}
      - {name: 'theta 180', duration_s: 0.25, valves: {Va: 0.0, Vb: 0.3, Vc: 0.3}}
      - {name: 'theta 195', duration_s: 0.25, valves: {Va: 0.0068, Vb: 0.2518, Vc: 0.3414}}
      - {name: 'theta 210', duration_s: 0.25, valves: {Va: 0.0268, Vb: 0.2, Vc: 0.3732}}
      - {name: 'theta 225', duration_s: 0.25, valves: {Va: 0.0586, Vb: 0.1482, Vc: 0.3932}}
      - {name: 'theta 240', duration_s: 0.25, valves: {Va: 0.1, Vb: 0.1, Vc: 0.4}}
      - {name: 'theta 255', duration_s: 0.25, valves: {Va: 0.1482, Vb: 0.0586, Vc: 0.3932}}
      - {name: 'theta 270', duration_s: 0.25, valves: {Va: 0.2, Vb: 0.0268, Vc: 0.3732}}
      - {name: 'theta 285', duration_s: 0.25, valves: {Va: 0.2518, Vb: 0.0068, Vc: 0.3414}}
      - {name: 'theta 300', duration_s: 0.25, valves: {Va: 0.3, Vb: 0.0, Vc: 0.3}}
      - {name: 'theta 315', duration_s: 0.25, valves: {Va: 0.3414, Vb: 0.0068, Vc: 0.2518}}
      - {name: 'theta 330', duration_s: 0.25, valves: {Va: 0.3732, Vb: 0.0268, Vc: 0.2}}
      - {name: 'theta 345', duration_s: 0.25, valves: {Va: 0.3932, Vb: 0.0586, Vc: 0.1482}}
      - {name: 'theta 360', duration_s: 0.25, valves: {Va: 0.4, Vb: 0.1, Vc: 0.1}}

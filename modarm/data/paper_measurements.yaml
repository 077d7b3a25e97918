# The paper's measured numbers (Kobayashi, Nabae & Suzumori, "Large Torsion Thin Artificial
# Muscles Tensegrity Structure for Twist Manipulation"), each with its source.
# Units: MPa, deg, g, s.  `modarm.experiments.paper.measurements()` reads this file; the
# `paper` materials preset (materials_paper.yaml) is calibrated to the module numbers.
module:
  psi_at_0_4_mpa_deg:
    "(A11 A21, A12 C22)": {value: 52.7, source: "§II-D, Fig. 11(a): measured torsion at 0.4 MPa"}
    "(A11 B21, A12 A22)": {value: -52.6, source: "§II-D, Fig. 11(a): the mirror arrangement at 0.4 MPa"}
  twist_unloaded_deg: {value: 100, source: "§III-B: 'each tensegrity produced 100 deg torsion' (twist- to twist+)"}
  twist_loss_under_cap_deg: {value: 20, source: "§III-B: 'under load, the torsion angle decreased by approximately 20 deg per module'"}
  twist_per_unit_deg: {value: 80, source: "§III-A: 'Module I can torsion by approximately 80 deg per unit'"}
  height_change: {value: 0.10, source: "§II-D: 'a height change of approximately 10%' (the measured height rose above 0.2 MPa)"}
arm:
  tip_rotation_per_loaded_twist_deg: {value: 160, source: "§III-B, Fig. 13(a)-(b): 'rotated approximately 160 deg'"}
  module_ii_contraction: {value: 0.50, source: "§III-A: 'Module II can contract by approximately 50%'"}
  mass_g: {value: 339, source: "§III-A: 'the mass of the robot is 339 g'"}
  turns_before_removal: {value: 4, source: "§III-B, Fig. 13(e): removed by lifting after turning it four times"}
  cycle_s:
    value: {down: 0.5, grip: 1.0, twist: 0.5, release: 0.5, lift: 0.5, twist_back: 0.5, total: 3.5}
    source: "§III-B: 'The actions 13(a) through 13(d) take a total of 3.5 s'"
  supply_mpa: {value: 0.4, source: "§II-D: pressures 0.0-0.4 MPa in 0.05 MPa steps"}

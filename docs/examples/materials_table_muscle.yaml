# Example materials file using a measured muscle table instead of the Tondu-Lopez law.
# muscle_table.csv here is itself sampled from the Tondu-Lopez defaults (an assumption),
# so this file gives nearly the same arm as the packaged defaults. Table paths are
# relative to this file; 'table: default' is the packaged synthetic thread table.
thread:
  natural_length_mm: 60
  table: default                   # = modarm/data/thread_default.csv (synthetic)
  branch: loading
  max_order: 12
  tolerance: 0.01
muscle:
  model: table
  table: muscle_table.csv          # columns pressure_mpa, contraction, tension_n
  passive:                         # still used by a table muscle when it is stretched
    stiffness_n: 3.0
    braid_angle_deg: 30.0
    lock_stiffness_n: 2000.0

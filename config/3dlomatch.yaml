# DIPR preset for indoor RGB-D fragments with low overlap (3DLoMatch, overlap 10-30 %).
# Overrides of preset 3dmatch (which overrides the defaults, dipr_ros/core/config.py).
# Paper values unless noted; the training-free matcher's values were chosen by measurement.
base: 3dmatch
name: 3dlomatch
benchmark: 3DLoMatch
classifier:
  global_threshold: 150
  local_thresholds: [15, 25, 35, 45]
refined_nodes:
  eps: [0.25, 0.30, 0.35, 0.40]
  min_pts: 5
acceptance:                  # zero false accepts on the real fragments + simulated rooms, this preset (RESULTS.md)
  min_sc_ratio: 0.216
  min_overlap: 0.206
  min_constraint: 0.16
pipeline:
  max_local_iterations: 4

# DIPR preset for indoor RGB-D fragments (3DLoMatch, overlap 10-30 %).
# Paper values unless noted; the training-free matcher's values were chosen by measurement.
name: 3dlomatch
benchmark: 3DLoMatch
pyramid:
  voxel_size: 0.025          # level 0 voxel (m); 5 levels: 2.5 ... 40 cm
  num_levels: 5
  base_radius: 2.5
  neighbor_limits: [37, 36, 36, 38, 36]
  fine_level: 2
  max_points: 0
matcher:
  name: fpfh
  weights: ""                # checkpoint for name: learned; empty = the one shipped for this preset (dipr_ros/weights, kitti only)
  fpfh:
    normal_level: 1
    normal_radius: 0.1
    feature_radius: 0.4
    max_neighbors: 64
    coarse_temperature: 0.03   # dual-normalised exp(-d^2/T) on unit Hellinger-FPFH node descriptors
    fine_temperature: 0.01
matching:
  num_correspondences: 1024  # paper 128 (learned); FPFH nodes need more hypotheses (sim RR 83 % vs 17 %)
  points_per_patch: 32
  dual_normalization: true
lgr:
  topk: 3
  score_threshold: 0.01
  acceptance_radius: 0.1
  min_local_correspondences: 3
  num_refinement_steps: 5
classifier:
  enabled: true
  metric: sc
  sc_distance: 0.05
  max_correspondences: 1000
  global_threshold: 150
  local_thresholds: [15, 25, 35, 45]
refined_nodes:
  method: dbscan
  eps: [0.25, 0.30, 0.35, 0.40]
  min_pts: 5
  max_adapt_steps: 10
  augment_radius: 0.25
  augment_growth: 1.1
  max_nodes: 256
  min_nodes: 5
icp:
  voxel_size: 0.025
  max_correspondence_distance: 0.1
  max_iterations: 30
  normal_radius: 0.08
  convergence: 1.0e-5
acceptance:                  # a result must pass these to be a success (calibrated: benchmarks/bench_acceptance.py)
  min_inlier_ratio: 0.0
  min_sc_fraction: 0.065          # SC / fine points; with min_overlap: recall 98 %, 85 of 233 wrong results still accepted (RESULTS.md)
  min_overlap: 0.12
  overlap_radius: 0.1          # m: the fine voxel
  min_constraint: 0.002         # right results >= 0.0047 (planar rooms)
prior:                       # a predicted transform (odometry: constant velocity) restricts coarse matching
  num_correspondences: 256
  node_radius: 0.6             # m: node pairs farther apart under the prediction are not matched
  min_sc_fraction: 0.09       # SC / fine points the restricted stage needs (else: the global stage runs)
  max_translation: 0.1         # m from the prediction
  max_rotation_deg: 5.0        # deg from the prediction
odometry:
  keyframe_policy: distance
  keyframe_distance: 0.2       # m
  keyframe_angle_deg: 10.0     # deg
  motion_prior: true
  deskew: true                 # scans with per-point time, by the constant velocity
  max_speed: 5.0              # m/s: a faster step is retried with the full pipeline, then rejected
  max_turn_rate_deg: 360.0      # deg/s, likewise
  local_map:                   # refinement against the last keyframes (point-to-plane ICP)
    enabled: true
    voxel_size: 0.05             # m: one map point and normal per voxel
    map_level: 1                # pyramid level of keyframe points put into the map
    source_level: 2             # pyramid level of scan points registered to the map
    normal_radius: 0.1
    max_range: 5.0            # m from the sensor
    max_keyframes: 20
    max_points: 300000
    max_iterations: 15
    convergence: 1.0e-3
    initial_threshold: 0.1      # m, until the DIPR-to-map deviations are known
    min_threshold: 0.01
    max_correction: 0.05         # m: a larger correction of the DIPR estimate is rejected
    max_correction_deg: 5.0
    min_overlap: 0.0
pipeline:
  max_local_iterations: 4
  refine: none
  device: cpu
  threads: 1                 # CPU threads of torch and KD-tree queries (0 = all cores)
  seed: 0
  min_inliers: 6
  min_points: 32
  max_extent: 100.0           # m across: wider clouds are rejected (units?)
  max_memory_mb: 4096.0       # working memory bound of one call

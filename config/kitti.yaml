# DIPR preset for outdoor spinning LiDAR (KITTI odometry, HDL-64E).
# Paper values unless noted; the training-free matcher's values were chosen by measurement.
name: kitti
benchmark: KITTI
pyramid:
  voxel_size: 0.3            # level 0 voxel (m); 6 levels: 0.3 ... 9.6 m
  num_levels: 6
  base_radius: 4.25
  neighbor_limits: [65, 63, 70, 74, 69, 58]
  fine_level: 2
  max_points: 0
matcher:
  name: fpfh
  weights: ""                # checkpoint for name: learned; empty = the one shipped for this preset (dipr_ros/weights, kitti only)
  fpfh:
    normal_level: 1
    normal_radius: 1.2
    feature_radius: 4.8
    max_neighbors: 64
    coarse_temperature: 0.03   # dual-normalised exp(-d^2/T) on unit Hellinger-FPFH node descriptors
    fine_temperature: 0.01
matching:
  num_correspondences: 512   # paper 256 (learned); FPFH node matching needs more hypotheses (sim RR 99 % vs 97 %)
  points_per_patch: 64
  dual_normalization: true
lgr:
  topk: 2
  score_threshold: 0.01
  acceptance_radius: 1.2         # paper 0.6 (learned); = fine voxel for FPFH
  min_local_correspondences: 3
  num_refinement_steps: 5
classifier:
  enabled: true
  metric: sc
  sc_distance: 0.3
  max_correspondences: 1000
  global_threshold: 150      # paper 30; authors' code 150: below it the sim pairs that failed at the global stage (SC 55-82) go on to local stages
  local_thresholds: [10, 0, -10, -20]   # paper {10, 0, -10}; a 4th for the 0-4 ablation
refined_nodes:
  method: dbscan
  eps: [3.0, 3.0, 3.0, 3.0]
  min_pts: 5
  max_adapt_steps: 10
  augment_radius: 0.25
  augment_growth: 1.1
  max_nodes: 256
  min_nodes: 5
icp:
  voxel_size: 0.3
  max_correspondence_distance: 1.0
  max_iterations: 30
  normal_radius: 1.0
  convergence: 1.0e-5
acceptance:                  # a result must pass these to be a success (calibrated: benchmarks/bench_acceptance.py)
  min_inlier_ratio: 0.0
  min_sc_fraction: 0.055     # SC / fine points: right results >= 0.071, wrong ones <= 0.044
  min_overlap: 0.45          # right >= 0.71, wrong <= 0.58 (a second guard)
  overlap_radius: 1.2        # m: the fine voxel
  min_constraint: 0.05       # right >= 0.25; a corridor 0.002, a tunnel 0.0003
prior:                       # a predicted transform (odometry: constant velocity) restricts coarse matching
  num_correspondences: 64     # the local map refines the estimate: 64 node pairs suffice (RPE equal, 128 costs +15 %)
  node_radius: 12.0             # m: node pairs farther apart under the prediction are not matched
  min_sc_fraction: 0.065       # SC / fine points the restricted stage needs (else: the global stage runs); real KITTI-raw steps score 0.15-0.27
  max_translation: 0.5         # m from the prediction
  max_rotation_deg: 2.0        # deg from the prediction
odometry:
  keyframe_policy: distance
  keyframe_distance: 1.0       # m
  keyframe_angle_deg: 10.0     # deg
  motion_prior: true
  deskew: true                 # scans with per-point time, by the constant velocity
  max_speed: 70.0              # m/s: a faster step is retried with the full pipeline, then rejected
  max_turn_rate_deg: 180.0      # deg/s, likewise
  local_map:                   # refinement against the last keyframes (point-to-plane ICP)
    enabled: true
    voxel_size: 0.6             # m: one map point and normal per voxel
    map_level: 1                # pyramid level of keyframe points put into the map
    source_level: 2             # pyramid level of scan points registered to the map
    normal_radius: 1.2
    max_range: 100.0            # m from the sensor
    max_keyframes: 20
    max_points: 300000
    max_iterations: 15
    convergence: 1.0e-3
    initial_threshold: 0.9      # m, until the DIPR-to-map deviations are known
    min_threshold: 0.1
    max_correction: 0.5         # m: a larger correction of the DIPR estimate is rejected
    max_correction_deg: 2.0
    min_overlap: 0.0
pipeline:
  max_local_iterations: 2
  refine: none
  device: cpu
  threads: 1                 # CPU threads of torch and KD-tree queries (0 = all cores)
  seed: 0
  min_inliers: 6
  min_points: 32
  max_extent: 2000.0           # m across: wider clouds are rejected (units?)
  max_memory_mb: 4096.0       # working memory bound of one call

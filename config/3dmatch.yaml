# DIPR preset for indoor RGB-D fragments (3DMatch, overlap > 30 %).
# Overrides of the defaults (preset kitti, dipr_ros/core/config.py): what differs indoors.
# Paper values unless noted; the training-free matcher's values were chosen by measurement.
name: 3dmatch
benchmark: 3DMatch
pyramid:
  voxel_size: 0.025          # level 0 voxel (m); 5 levels: 2.5 ... 40 cm
  num_levels: 5
  base_radius: 2.5
  neighbor_limits: [37, 36, 36, 38, 36]
matcher:
  fpfh:
    normal_radius: 0.1
    feature_radius: 0.4
matching:
  num_correspondences: 1024  # paper 128 (learned); FPFH nodes need more hypotheses (sim RR 83 % vs 17 %)
  points_per_patch: 32
lgr:
  topk: 3
  acceptance_radius: 0.1
classifier:
  sc_distance: 0.05
  global_threshold: 200
  local_thresholds: [20, 0, -20, -40]
refined_nodes:
  eps: [0.125, 0.25, 0.375, 0.5]
  min_pts: 3
icp:
  voxel_size: 0.025
  max_correspondence_distance: 0.1
  normal_radius: 0.08
acceptance:                  # fitted on the real fragments + simulated rooms: benchmarks/bench_acceptance.py
  min_sc_ratio: 0.143            # SC / correspondences scored (real negatives <= 0.152, refused by the others too)
  min_overlap: 0.25
  overlap_radius: 0.05           # m: two level-0 voxels (at 10 cm a point of another room lies near some surface)
  min_constraint: 0.031          # real right results >= 0.047; 0.16 also refuses simulated rooms of one generator that look alike, but half the right simulated results
prior:                       # a predicted transform (odometry: constant velocity) restricts coarse matching
  num_correspondences: 256
  node_radius: 0.6             # m: node pairs farther apart under the prediction are not matched
  min_sc_fraction: 0.09       # SC / fine points the restricted stage needs (else: the global stage runs)
  max_translation: 0.1         # m from the prediction
  max_rotation_deg: 5.0        # deg from the prediction
odometry:
  keyframe_distance: 0.2       # m
  max_speed: 5.0              # m/s: a faster step is retried with the full pipeline, then rejected
  max_turn_rate_deg: 360.0      # deg/s, likewise
  recovery_threshold: 0.2      # m: the map search that retries a failed step (kitti 2 m outdoors)
  local_map:                   # refinement against the last keyframes (point-to-plane ICP)
    voxel_size: 0.05             # m: one map point and normal per voxel
    normal_radius: 0.1
    max_range: 5.0            # m from the sensor
    initial_threshold: 0.1      # m, until the DIPR-to-map deviations are known
    min_threshold: 0.01
    max_correction: 0.05         # m: a larger correction of the DIPR estimate is rejected
    max_correction_deg: 5.0
pipeline:
  max_local_iterations: 3
  refine: none                # the pair ICP does not pay indoors: +0.19-0.28 s a dev pair (2x), RMSE 3.2/3.7/4.7 -> 2.9/5.5/3.7 cm
  max_extent: 100.0           # m across: wider clouds are rejected (units?)

# DIPR preset for indoor RGB-D fragments (3DMatch, overlap > 30 %).
# Paper values unless noted; the training-free matcher's values were chosen by measurement.
name: 3dmatch
benchmark: 3DMatch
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
  global_threshold: 200
  local_thresholds: [20, 0, -20, -40]
refined_nodes:
  method: dbscan
  eps: [0.125, 0.25, 0.375, 0.5]
  min_pts: 3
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
pipeline:
  max_local_iterations: 3
  refine: none
  device: cpu
  seed: 0
  min_inliers: 6
  min_points: 32

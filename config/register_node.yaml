# register_node parameters (an example for --ros-args --params-file):
#   ros2 run dipr_ros register_node --ros-args --params-file config/register_node.yaml \
#       -r points:=/velodyne_points
# `/**:` matches the node under any name and namespace. Floating-point parameters must be written
# with a decimal point (1.0, not 1): ROS rejects an integer for a double parameter.
# Read-only parameters (mode, preset, matcher, device, overrides, queue_size, threads, prefetch,
# warm_up, pair_policy, sync_buffer, map_voxel, map_max_points) need a restart; the others can be changed with
# `ros2 param set` and are validated.
# QoS of every subscription and publisher but /tf: qos_overrides.<topic>.<subscription|publisher>.
# <reliability|history|depth>, e.g. `qos_overrides./points.subscription.reliability: reliable`.
/**:
  ros__parameters:
    mode: consecutive            # consecutive (odometry on `points`) | pair (source_points -> target_points)
    preset: kitti                # kitti | 3dmatch | 3dlomatch | /path/to/preset.yaml
    matcher: fpfh                # training-free matcher; learned = the shipped network
    device: cpu                  # cpu | cuda | auto
    overrides: [""]              # extra pipeline settings, e.g. ["lgr.acceptance_radius=1.0"]
    max_local_iterations: -1     # -1: the preset's value (kitti: 2); 0..8
    classifier_enabled: true     # SC Classifier early exit
    refine: icp                  # none | icp (pair mode; consecutive mode: the local map refines)
    queue_size: 1                # bounded worker queue, oldest dropped (counted) when full
    threads: 1                   # CPU threads of torch and KD-tree queries (0 = all cores)
    prefetch: true               # prepare the next cloud on a second thread while one is registered
    warm_up: true                # run every stage once on a synthetic drive at start
    # pair mode
    sync_slop: 0.05              # s, pair_policy stamp
    pair_policy: stamp           # stamp | latest_target
    sync_buffer: 10              # unmatched clouds kept per side
    # consecutive mode
    keyframe_policy: distance    # distance | angle | always
    keyframe_distance: 1.0       # m
    keyframe_angle_deg: 10.0     # deg
    odom_frame: odom
    base_frame: ""               # REP 105 base frame, e.g. base_link; "" = the sensor frame itself
    sensor_frame: ""             # "" = the cloud's header.frame_id
    base_to_sensor: []           # when TF has no base_frame -> sensor: [x, y, z, roll, pitch, yaw]
    tf_timeout: 1.0              # s a scan waits for base_frame -> sensor on TF (found once)
    path_max_length: 1000
    publish_tf: true             # odom -> base frame on /tf (tf2_ros, else tf2_msgs)
    publish_clouds: true         # registered_scan (sensor frame) and local_map (odom_frame)
    scan_period: 0.0             # s of stamps between two registered_scan messages (0 = every scan)
    map_period: 1.0              # s of stamps between two local_map messages
    keep_map: false              # keep the registered scans as a voxel map for ~/save_map
    map_path: map.ply            # ~/save_map writes here (.ply or .pcd)
    map_voxel: 0.1               # m, one map point per voxel (read-only)
    map_max_points: 2000000      # the voxel doubles when the map would hold more (read-only)
    # input stamps and shutdown
    max_stamp_gap: 1.0           # s: larger forward jumps WARN; older than the keyframe by more resets
    shutdown_timeout: 5.0        # s: SIGINT / SIGTERM wait at most this long for the job in progress
    # diagnostics
    min_inliers_warn: 30
    late_stage_warn: 2
    use_sim_time: false

"""What bench_realtime measures: the DIPR, anchor, pair-mode and node variants, the data, the
sizes of a full and a quick run, and the goals the runs are checked against."""

from __future__ import annotations

import os

from methods import NO_GROUND_Z

REAL_BAG = "rosbag_kitti_raw22"
KITTI_PAIR = "lidar_kitti00_f0_f1"
CLOUD_TOPIC, REFERENCE_TOPIC = "/velodyne_points", "/ground_truth/velodyne_pose"

# DIPR variants: name -> label, torch threads (torch.set_num_threads and OMP_NUM_THREADS), dotted
# config overrides of DiprPipeline("kitti", overrides), keyword arguments of ScanOdometry, extra
# environment of the worker process. Add a row to measure new code, e.g. (names of the new
# settings as the new code spells them)
#   "dipr_prior_t1": {"label": "DIPR + gated prior, 1 thread", "threads": 1,
#                     "overrides": {"runtime.threads": 1}, "odometry": {"motion_prior": True},
#                     "env": {"OMP_WAIT_POLICY": "PASSIVE"}},
DIPR_VARIANTS = {
    "dipr": {
        "label": "DIPR defaults (1 thread, gated prior, local map)",
        "threads": 1,
        "overrides": {},
        "odometry": {},
        "env": {},
    },
    "dipr_no_map": {
        "label": "DIPR, no local map",
        "threads": 1,
        "overrides": {"odometry.local_map.enabled": False},
        "odometry": {},
        "env": {},
    },
    "dipr_no_prior": {
        "label": "DIPR, no motion prior",
        "threads": 1,
        "overrides": {},
        "odometry": {"motion_prior": False},
        "env": {},
    },
    "dipr_pipeline": {
        "label": "DIPR, no prior, no map (pipeline + cached keyframe)",
        "threads": 1,
        "overrides": {"odometry.local_map.enabled": False},
        "odometry": {"motion_prior": False},
        "env": {},
    },
    "dipr_t2": {
        "label": "DIPR defaults, 2 threads",
        "threads": 2,
        "overrides": {"pipeline.threads": 2},
        "odometry": {},
        "env": {},
    },
}
DIPR_PRESET = "kitti"
# the alternatives: name -> label and the module it needs; they get every core of the machine.
# kiss_icp_no_ground: KISS-ICP on the points above NO_GROUND_Z (sensor frame; methods.py):
# the simulated ground is exactly flat and holds KISS-ICP's point-to-point ICP near zero motion
ANCHORS = {
    "kiss_icp": {"label": "KISS-ICP 1.3.0", "module": "kiss_icp"},
    "kiss_icp_no_ground": {
        "label": f"KISS-ICP 1.3.0, points above z = {NO_GROUND_Z} m",
        "module": "kiss_icp",
    },
    "small_gicp": {"label": "small_gicp GICP, const. velocity", "module": "small_gicp"},
}
ANCHOR_THREADS = os.cpu_count() or 1
# pair mode: name -> label, torch threads, overrides, runner (a name of pair_mode.PAIR_RUNNERS)
PAIR_VARIANTS = {
    "pair_t1": {
        "label": "register(source, target), 1 thread",
        "threads": 1,
        "overrides": {},
        "runner": "register",
    },
    "pair_cached_t1": {
        "label": "register(source, prepared target), 1 thread",
        "threads": 1,
        "overrides": {},
        "runner": "cached_target",
    },
    "pair_t2": {
        "label": "register(source, target), 2 threads",
        "threads": 2,
        "overrides": {"pipeline.threads": 2},
        "runner": "register",
    },
    "pair_cached_t2": {
        "label": "register(source, prepared target), 2 threads",
        "threads": 2,
        "overrides": {"pipeline.threads": 2},
        "runner": "cached_target",
    },
}
# the live node: name -> label and ROS parameters on top of NODE_PARAMS (e.g. a threads setting)
NODE_PARAMS = {"mode": "consecutive", "queue_size": 1, "use_sim_time": True}
NODE_VARIANTS = {
    "node": {"label": "register_node, consecutive, defaults (prefetch)", "params": {}},
    "node_no_prefetch": {"label": "register_node, prefetch off", "params": {"prefetch": False}},
}

SIM = {"speed_mps": 10.0, "rate_hz": 10.0}
GAP_LENGTHS = (3, 4, 5)  # runs of dropped scans in sim_gaps (placed by odometry.gap_plan)
JUMP_FRACTIONS = (0.15, 0.4, 0.65, 0.9)  # where the far-away scans replace the drive's own
# the goals of issues 10 and 14, checked per DIPR variant (quiet runs unless named)
GOALS = {"frame_median_s": 0.10, "x_kiss_icp": 1.5, "hog_over_quiet": 1.5}
GATE_TOLERANCE = (0.5, 2.0)  # m, deg: an accepted step further than this from the full pipeline's
WARMUP_FRAMES = 3  # run once untimed on a throw-away instance before the timed pass
PAIR_REPEAT = 10
# a short sequence runs this many times, every method once per round (interleaved), and its times
# are pooled: a slow spell of the shared machine then falls on every method, not on one
ROUNDS = 5
ROUNDS_MAX_FRAMES = 50  # sequences up to this long (the real bag) get the rounds; longer run once
QUICK = {
    "sim_scans": 10,
    "azimuth_steps": 600,
    "real_scans": 3,
    "gaps": (3,),
    "jumps": (0.2,),
    "pair_repeat": 1,
    "warmup_frames": 2,
    "rounds": 1,
}
# which modules a worker role needs (its interpreter is the first of this one, .venv,
# .venv-anchors that imports them); an anchor's role is its module
ROLE_MODULES = {"dipr": ("torch",), "node": ("rclpy",)}

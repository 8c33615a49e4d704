"""The ROS-free per-stream logic that register_node and dipr_replay share (above core / io /
network, below the tools and the node).

* :mod:`.settings`: the node's parameters (one table: defaults, ranges, choices, read-only) and
  their validation; dipr_replay takes its defaults from the same table,
* :mod:`.jobs`: the bounded drop-oldest queue between callbacks and the worker,
* :mod:`.frontend`: what the worker does with one scan or one pair (decode, odometry /
  registration, diagnosis),
* :mod:`.worker`: a front-end's two phases on two threads.

Nothing here imports rclpy.
"""

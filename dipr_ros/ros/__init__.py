"""The ROS 2 side of dipr_ros: the `register_node` node and its helpers.

* :mod:`.settings`: the node's parameters (one table: defaults, ranges, choices, read-only) and
  their validation (ROS-free),
* :mod:`.jobs`: the bounded drop-oldest queue between callbacks and the worker (ROS-free),
* :mod:`.frontend`: what the worker does with one scan or one pair (decode, odometry /
  registration, diagnosis; ROS-free),
* :mod:`.messages`: conversions between numpy / core results and ROS messages (needs rclpy),
* :mod:`.register_node`: the node (parameters, subscriptions, publishers, worker) and `main`,
* :mod:`.harness`: a client node and a subprocess wrapper used by the live demo, the tests and
  the benchmark,
* :mod:`.live_demo`: `make run`: a simulated drive published to the node over DDS.

Importing this package does not import rclpy; only `messages`, `register_node`, `harness` and
`live_demo` do.
"""

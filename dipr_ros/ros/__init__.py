"""The ROS 2 side of dipr_ros: the `register_node` node and its helpers.

* :mod:`.messages`: conversions between numpy / core results and ROS messages (needs rclpy),
* :mod:`.frames`: REP 105 frame math (base frame, extrinsics, twist and covariance transport),
* :mod:`.register_node`: the node (parameters, subscriptions, publishers, worker) and `main`,
* :mod:`.harness`: a client node and a subprocess wrapper used by the live demo, the tests and
  the benchmark,
* :mod:`.live_demo`: `make run`: a simulated drive published to the node over DDS.

What the node does with a scan is ROS-free and shared with dipr_replay: `dipr_ros.app`
(parameters, jobs, front-end, worker; `dipr_ros.ros.settings` / `.jobs` / `.frontend` / `.worker`
still import them from there).

Importing this package does not import rclpy; only `messages`, `register_node`, `harness` and
`live_demo` do.
"""

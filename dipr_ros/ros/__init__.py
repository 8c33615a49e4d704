"""The ROS 2 side of dipr_ros: the `register_node` node and its helpers.

* :mod:`.messages`: conversions between numpy / core results and ROS messages (needs rclpy),
* :mod:`.frames`: REP 105 frame math (base frame, extrinsics, twist and covariance transport),
* :mod:`.register_node`: the node (parameters, subscriptions, publishers, worker),
* :mod:`.node_main`: its command line (`register_node`, `--help` without torch), which imports
  the node on use (never the other way round),
* :mod:`.harness`: a client node and a subprocess wrapper used by the live demo, the tests and
  the benchmark,
* :mod:`.live_demo`: `make run`: a simulated drive published to the node over DDS.

What the node does with a scan is ROS-free and shared with dipr_replay: `dipr_ros.app`
(parameters, jobs, front-end, worker; import them from there).

Importing this package does not import rclpy; only `messages`, `register_node`, `harness` and
`live_demo` do (`node_main` when it starts the node).
"""

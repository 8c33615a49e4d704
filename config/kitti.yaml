# DIPR preset for outdoor spinning LiDAR (KITTI odometry, HDL-64E).
# Its values are the defaults of the configuration dataclasses (dipr_ros/core/config.py, with
# a comment at each value that is not the paper's); this file only names the preset. A value
# set here would override the default, as in the other presets.
name: kitti
benchmark: KITTI

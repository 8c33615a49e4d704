"""ROS-free readers and writers of message layouts (PointCloud2) and trajectory files."""

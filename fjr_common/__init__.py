"""Shared by every fjr node and offline tool: the parameter schema (``params``, ROS-free)
and its binding to a ROS 2 node (``ros_params``)."""

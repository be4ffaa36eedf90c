"""fjr_control: the paper's three-step smooth sliding-mode backstepping law (ROS-free core)."""

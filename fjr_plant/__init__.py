"""fjr_plant: ROS-free model and simulator of a constrained flexible-joint robot."""

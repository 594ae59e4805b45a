"""ROS 2 interoperability without ROS: CDR messages, rmw_zenoh keys, platoon-ros2."""

"""ROS 2 over Zenoh without ROS: CDR messages and rmw_zenoh / zenoh-bridge-ros2dds keys
(in drivers/ so the ros2_* drivers can speak them; agent/ros2 builds platoon-ros2 on them)."""

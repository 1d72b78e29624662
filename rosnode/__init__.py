"""`ddmr ros`: the robot as a ROS 2 (Jazzy, rclpy) node (docs/ROS.md).

rclpy and the message packages are imported only inside the functions that need them, so
the limiter (limits), path timing (path_timing), parameters (config) and the environment
rule (rosenv) import, and are tested, without ROS. Only cli/ imports this package.
"""

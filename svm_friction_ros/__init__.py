"""
PD + SVM friction compensation (Zheng, Su, Mueller) on an emulated servo.

ROS-free core, thin rclpy nodes.
"""

"""Pieces shared by every balloon package: topic names, QoS, parameter files, node helpers.

`topics`, `requirement` and `paramfile` are ROS-free; `qos` and `node_util` import rclpy and are for node shells.
"""

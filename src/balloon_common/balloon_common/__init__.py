"""Pieces shared by every balloon package: topic names, QoS, parameter files, node helpers.

`topics`, `requirement` and `paramfile` are ROS-free; `qos`, `node_util`, `ledger` and `pacing`
import rclpy and are for node shells.
"""

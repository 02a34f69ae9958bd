"""Scenario simulator: the paper's scenes as real Velodyne packets, with ground truth.

``scene`` (YAML models) -> ``motion`` (where every agent is at any time) -> ``raycast`` (compiled
ray/scene intersection) -> ``lidar`` (firings in real packet order, packed byte-exact) -> outputs
(pcap, UDP) and ``truth`` (poses, boxes, TTC/EIP per pair).
"""

"""Shared pytest fixtures.

Node tests run real rclpy over real DDS (Fast DDS). Every test session picks its own
ROS_DOMAIN_ID (unless the caller set one) so parallel runs on one machine never cross-talk,
and every node test gets its own rclpy Context. Like every process of a deployment, the
session uses the package's Fast DDS profile (set before any participant exists).
"""
from __future__ import annotations

import os
import random

import pytest

if "ROS_DOMAIN_ID" not in os.environ:
    os.environ["ROS_DOMAIN_ID"] = str(random.Random(os.getpid()).randint(1, 200))
os.environ.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
# Localhost-only discovery keeps DDS traffic on loopback.
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
from mocap_nodes.launch_config import use_node_environment  # noqa: E402

use_node_environment()


@pytest.fixture
def ros_context():
    """An initialised rclpy Context on this run's domain; shut down after the test."""
    import rclpy  # real rclpy is a hard requirement of the test suite

    ctx = rclpy.context.Context()
    rclpy.init(context=ctx, domain_id=int(os.environ["ROS_DOMAIN_ID"]))
    try:
        yield ctx
    finally:
        if ctx.ok():
            rclpy.shutdown(context=ctx)

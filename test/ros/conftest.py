"""Fixtures for tests that start real rclpy processes: an isolated, loopback-only ROS graph."""

import os
import random

import pytest


@pytest.fixture
def ros_env(monkeypatch):
    """Environment for child processes and this one: a private domain id, localhost discovery."""
    domain = str(random.Random(os.getpid()).randint(1, 100))
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = domain
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["RMW_IMPLEMENTATION"] = "rmw_fastrtps_cpp"
    env["PYTHONUNBUFFERED"] = "1"
    for key in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "RMW_IMPLEMENTATION"):
        monkeypatch.setenv(key, env[key])
    return env

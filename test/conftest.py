"""Pytest configuration shared by the flexarm_ros tests."""

import pytest


def pytest_configure(config):
    """Register the markers used by the test suite."""
    config.addinivalue_line(
        'markers', 'linter: style checks (flake8, pep257), as ament_flake8/ament_pep257 do')
    config.addinivalue_line(
        'markers', 'slow: tests that take seconds or more; run by default')


@pytest.fixture(scope='module')
def ros():
    """Give each test module its own ROS context, executor and spin thread."""
    from ros_helpers import RosHarness  # imported here: most tests need no rclpy
    harness = RosHarness()
    yield harness
    harness.shutdown()


@pytest.fixture
def cleanup(ros):
    """Remove the nodes a test added and raise what their callbacks raised."""
    before = list(ros.nodes)
    yield
    for node in [n for n in ros.nodes if n not in before]:
        ros.remove(node)
    ros.check()

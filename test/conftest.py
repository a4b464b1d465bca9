"""Pytest configuration shared by the flexarm_ros tests."""


def pytest_configure(config):
    """Register the markers used by the test suite."""
    config.addinivalue_line(
        'markers', 'linter: style checks (flake8, pep257), as ament_flake8/ament_pep257 do')
    config.addinivalue_line(
        'markers', 'slow: tests that take seconds or more; run by default')

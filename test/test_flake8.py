"""
Run flake8 with the ament_flake8 configuration of ``setup.cfg``.

The plugin set is the one ament_flake8 (ROS 2 Jazzy) uses; the test fails if
one of those plugins is missing, so that it cannot pass by checking less.
"""

import os
import subprocess
import sys

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIG = os.path.join(REPO, 'setup.cfg')
# Paths that must exist, and paths that are checked when they exist.
REQUIRED_PATHS = ['flexarm_ros', 'test', 'setup.py']
OPTIONAL_PATHS = ['bench']
# Names as `flake8 --version` reports the plugins of ament_flake8.
REQUIRED_PLUGINS = [
    'flake8-builtins',
    'flake8-comprehensions',
    'flake8-docstrings',
    'flake8-quotes',
    'import_order',
]


def _flake8(*args):
    return subprocess.run(
        [sys.executable, '-m', 'flake8', *args],
        cwd=REPO, capture_output=True, text=True, timeout=600)


@pytest.mark.linter
def test_flake8_plugins_installed():
    proc = _flake8('--version')
    assert proc.returncode == 0, proc.stderr
    # `flake8 --version` wraps long lines and spells import-order either way.
    version = ' '.join(proc.stdout.split()).replace('-', '_')
    missing = [p for p in REQUIRED_PLUGINS if p.replace('-', '_') not in version]
    assert not missing, f'flake8 plugins missing: {missing}\n{proc.stdout}'


@pytest.mark.linter
def test_flake8():
    for path in REQUIRED_PATHS:
        assert os.path.exists(os.path.join(REPO, path)), path
    paths = REQUIRED_PATHS + [
        p for p in OPTIONAL_PATHS if os.path.exists(os.path.join(REPO, p))]
    proc = _flake8('--config', CONFIG, *paths)
    report = proc.stdout + proc.stderr
    returncode = proc.returncode
    assert returncode == 0, f'flake8 found errors:\n{report}'

"""
Check docstrings the way ament_pep257 (ROS 2 Jazzy) does.

ament_pep257's default "ament" convention runs pydocstyle with every error
code enabled except ``AMENT_IGNORE`` below; among others this enforces D213
(a multi-line summary starts on the second line) and D413 (a blank line after
the last section).
"""

import os
import subprocess
import sys

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PATHS = ['flexarm_ros']
AMENT_IGNORE = [
    'D100', 'D101', 'D102', 'D103', 'D104', 'D105', 'D106', 'D107',
    'D203', 'D212', 'D404',
]


@pytest.mark.linter
def test_pep257():
    for path in PATHS:
        assert os.path.isdir(os.path.join(REPO, path)), path
    cmd = [
        sys.executable, '-m', 'pydocstyle',
        '--ignore=' + ','.join(AMENT_IGNORE),
        # the file and directory filters ament_pep257 passes
        r'--match=.*\.py',
        r'--match-dir=[^\._].*',
        *PATHS,
    ]
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=600)
    report = proc.stdout + proc.stderr
    returncode = proc.returncode
    assert returncode == 0, f'pydocstyle (ament convention) found errors:\n{report}'

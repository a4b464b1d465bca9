"""
Packaging checks: package.xml, setup.cfg, a colcon build and pip's scripts.

The colcon test builds a copy of the repository in a temporary workspace, as
``colcon build`` would in a ROS 2 workspace, with FLEXARM_NO_ROS_WHEELS=1.
"""

import configparser
import importlib.metadata
import importlib.util
import os
import re
import shutil
import subprocess
import sys
import sysconfig
import xml.etree.ElementTree as ET

import pytest

#: No numba kernel runs here, in this process or in the processes it starts: the
#: module does not wait for the session's warm-up (conftest.py).
pytestmark = pytest.mark.no_kernels

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PKG = 'flexarm_ros'
EXEC_DEPENDS = [
    'rclpy', 'sensor_msgs', 'std_msgs', 'std_srvs', 'rosgraph_msgs', 'diagnostic_msgs',
    'python3-numpy', 'python3-numba', 'python3-yaml', 'python3-matplotlib', 'python3-mcap-pip',
]
TEST_DEPENDS = ['ament_flake8', 'ament_pep257', 'python3-pytest']
CONSOLE_SCRIPTS = {'flexarm-sim': 'flexarm_ros.cli.sim:main'}
# Left out of the copy that colcon builds: only at the top of the repository ...
_TOP_IGNORE = {'.git', 'build', 'install', 'log', 'runs', '.cache', '.pytest_cache'}
# ... and at any depth.
_ANY_IGNORE = {'__pycache__'}


def _package_xml():
    return ET.parse(os.path.join(REPO, 'package.xml')).getroot()


def _version_of_init():
    with open(os.path.join(REPO, PKG, '__init__.py'), encoding='utf-8') as stream:
        match = re.search(r"^__version__ = '([^']+)'$", stream.read(), re.MULTILINE)
    assert match, '__version__ not found in flexarm_ros/__init__.py'
    return match.group(1)


def test_package_xml():
    root = _package_xml()
    assert root.tag == 'package'
    assert root.get('format') == '3'
    assert root.findtext('name') == PKG
    assert root.findtext('version') == _version_of_init()
    assert root.findtext('license') == 'Apache-2.0'
    assert root.findtext('description').strip()
    maintainer = root.find('maintainer')
    assert maintainer is not None and maintainer.get('email')
    exec_depends = {e.text for e in root.findall('exec_depend')}
    assert set(EXEC_DEPENDS) <= exec_depends, set(EXEC_DEPENDS) - exec_depends
    test_depends = {e.text for e in root.findall('test_depend')}
    assert set(TEST_DEPENDS) <= test_depends, set(TEST_DEPENDS) - test_depends
    assert root.findtext('export/build_type') == 'ament_python'


def test_resource_marker_and_setup_cfg():
    assert os.path.isfile(os.path.join(REPO, 'resource', PKG))
    cfg = configparser.ConfigParser(interpolation=None)
    cfg.read(os.path.join(REPO, 'setup.cfg'))
    # underscores, never dashes: `ros2 run` looks in lib/<package>
    assert cfg.get('develop', 'script_dir') == '$base/lib/' + PKG
    assert cfg.get('install', 'install_scripts') == '$base/lib/' + PKG
    assert cfg.getint('flake8', 'max-line-length') == 99
    assert cfg.get('flake8', 'import-order-style') == 'google'


def _colcon_command():
    if importlib.util.find_spec('colcon') and importlib.util.find_spec('colcon_core'):
        return [sys.executable, '-m', 'colcon']
    exe = shutil.which('colcon')
    return [exe] if exe else None


def _ignore_for_copy(directory, names):
    ignored = {n for n in names if n in _ANY_IGNORE or n.endswith('.egg-info')}
    if os.path.abspath(directory) == REPO:
        ignored |= {n for n in names
                    if n in _TOP_IGNORE or n.startswith('.venv') or n == 'venv'}
    return ignored


@pytest.mark.slow
def test_colcon_build(tmp_path):
    colcon = _colcon_command()
    if colcon is None:
        pytest.skip('colcon is not installed (pip install .[test] brings it)')
    shutil.copytree(REPO, tmp_path / 'src' / PKG, ignore=_ignore_for_copy)
    env = dict(os.environ)
    for var in ('COLCON_DEFAULTS_FILE', 'COLCON_LOG_PATH', 'COLCON_EXTENSION_BLOCKLIST'):
        env.pop(var, None)
    env['COLCON_HOME'] = str(tmp_path / 'colcon_home')
    env['FLEXARM_NO_ROS_WHEELS'] = '1'
    cmd = colcon + [
        '--log-base', 'L', 'build', '--base-paths', 'src',
        '--build-base', 'B', '--install-base', 'I',
        '--event-handlers', 'console_direct+',
    ]
    proc = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=900)
    output = proc.stdout + proc.stderr
    assert proc.returncode == 0, f'colcon build failed:\n{output}'

    prefix = tmp_path / 'I' / PKG
    for rel in (
        f'lib/{PKG}/flexarm-sim',
        f'share/ament_index/resource_index/packages/{PKG}',
        f'share/{PKG}/package.xml',
        f'share/{PKG}/config/flexarm.yaml',
    ):
        assert (prefix / rel).is_file(), f'{rel} not installed; colcon said:\n{output}'
    assert os.access(prefix / 'lib' / PKG / 'flexarm-sim', os.X_OK)
    scenarios = sorted(os.listdir(os.path.join(REPO, 'config', 'scenarios'))) \
        if os.path.isdir(os.path.join(REPO, 'config', 'scenarios')) else []
    for name in (n for n in scenarios if n.endswith('.yaml')):
        assert (prefix / 'share' / PKG / 'config' / 'scenarios' / name).is_file(), name
    # no ROS wheels in the requirements of a colcon build
    requires = list(prefix.glob('lib/python*/site-packages/*.egg-info/requires.txt'))
    assert requires, 'no egg-info installed'
    install_requires = requires[0].read_text().split('\n\n')[0]
    assert 'ros-jazzy' not in install_requires, install_requires

    # the package imports from the install space, and the ament index finds it
    site = next(prefix.glob('lib/python*/site-packages'))
    probe_env = dict(env, PYTHONPATH=str(site), AMENT_PREFIX_PATH=str(prefix))
    probe = (
        'import flexarm_ros; print(flexarm_ros.__file__)\n'
        'try:\n'
        '    from ament_index_python.packages import get_package_share_directory\n'
        'except ImportError:\n'
        '    pass\n'
        'else:\n'
        f'    print(get_package_share_directory({PKG!r}))\n'
    )
    proc = subprocess.run([sys.executable, '-c', probe], cwd=tmp_path, env=probe_env,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.split()
    assert lines[0].startswith(str(site)), lines
    if len(lines) > 1:
        assert os.path.samefile(lines[1], prefix / 'share' / PKG), lines


def test_console_scripts_metadata():
    try:
        dist = importlib.metadata.distribution(PKG)
    except importlib.metadata.PackageNotFoundError:
        pytest.skip('flexarm_ros is not installed (pip install .)')
    scripts = {ep.name: ep.value for ep in dist.entry_points
               if ep.group == 'console_scripts'}
    for name, target in CONSOLE_SCRIPTS.items():
        assert scripts.get(name) == target, scripts


def test_pip_puts_scripts_on_path():
    if sys.prefix == sys.base_prefix:
        pytest.skip('not running inside a virtual environment')
    bin_dir = sysconfig.get_path('scripts')
    for name in CONSOLE_SCRIPTS:
        found = shutil.which(name, path=bin_dir)
        assert found, f'{name} not in {bin_dir}: was the package installed with pip?'
        assert os.path.samefile(os.path.dirname(found), bin_dir), found
    # `pip install .` ignores setup.cfg's install_scripts (that is for colcon)
    assert not os.path.exists(os.path.join(sys.prefix, 'lib', PKG, 'flexarm-sim'))

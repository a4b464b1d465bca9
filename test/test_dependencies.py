"""
Dependencies declared exactly where imported: setup.py and package.xml against the imports.

The imports are read from the sources (``ast``): those of ``flexarm_ros`` must
be in ``install_requires`` and in ``<exec_depend>``, those of ``test/`` and
``bench/`` there or in the ``test`` extra and ``<test_depend>``. And the other
way round: nothing is declared that nothing imports, but for the tools the
tests run as commands and the RMW implementation rclpy loads.
"""

import ast
import importlib.metadata
import os
import re
import runpy
import sys
import xml.etree.ElementTree as ET

import pytest

#: No numba kernel runs here, in this process or in the processes it starts: the
#: module does not wait for the session's warm-up (conftest.py).
pytestmark = pytest.mark.no_kernels

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
#: Import name -> (pip requirement that brings it, rosdep key) for the package.
RUNTIME = {
    'numpy': ('numpy', 'python3-numpy'),
    'numba': ('numba', 'python3-numba'),
    'yaml': ('PyYAML', 'python3-yaml'),
    'matplotlib': ('matplotlib', 'python3-matplotlib'),
    'mcap': ('mcap', 'python3-mcap-pip'),
    'lz4': ('lz4', 'python3-lz4-pip'),
    'zstandard': ('zstandard', 'python3-zstandard-pip'),
    # detector campaigns: the spec, the cluster (Dask distributed), the tables, the intervals
    'pydantic': ('pydantic', 'python3-pydantic'),
    'distributed': ('distributed', 'python3-distributed-pip'),
    'dask': ('dask', 'python3-dask-pip'),
    'pyarrow': ('pyarrow', 'python3-pyarrow-pip'),
    'scipy': ('scipy', 'python3-scipy'),
    # the animations' frames (Pillow also comes with matplotlib, but we import it)
    'PIL': ('pillow', 'python3-pil'),
    # ROS: pip gets them from the Jazzy wheels, rosdep by package name
    'rclpy': ('ros-jazzy-rclpy', 'rclpy'),
    'ament_index_python': ('ros-jazzy-rclpy', 'ament_index_python'),
    'builtin_interfaces': ('ros-jazzy-rclpy', 'builtin_interfaces'),
    'rcl_interfaces': ('ros-jazzy-rclpy', 'rcl_interfaces'),
    'rosgraph_msgs': ('ros-jazzy-rclpy', 'rosgraph_msgs'),
    'diagnostic_msgs': ('ros-jazzy-common-interfaces', 'diagnostic_msgs'),
    'sensor_msgs': ('ros-jazzy-common-interfaces', 'sensor_msgs'),
    'std_msgs': ('ros-jazzy-common-interfaces', 'std_msgs'),
    'std_srvs': ('ros-jazzy-common-interfaces', 'std_srvs'),
    'visualization_msgs': ('ros-jazzy-common-interfaces', 'visualization_msgs'),
    'geometry_msgs': ('ros-jazzy-common-interfaces', 'geometry_msgs'),
}
#: Imported only where a feature needs it, with a clear error without it: module ->
#: (pip requirement, the setup.py extra that declares it). No rosdep key: optional.
OPTIONAL = {
    'imageio_ffmpeg': ('imageio-ffmpeg', 'video'),
}
#: The same for what only the tests and benchmarks import.
TESTING = {
    'pytest': ('pytest', 'python3-pytest'),
    'hypothesis': ('hypothesis', 'python3-hypothesis'),
    'rosbags': ('rosbags', 'python3-rosbags-pip'),
}
#: Imported by the tests to read setup.py: the build backend of pyproject.toml.
BUILD = {'setuptools'}
#: Declared without an import: run as commands by the tests, or loaded by rclpy.
NOT_IMPORTED = {
    'ros-jazzy-rmw-fastrtps-cpp': 'the RMW implementation rclpy loads',
    'pytest-xdist': 'a pytest plugin: the suite on three workers (-n 3)',
    'python3-pytest-xdist': 'the rosdep key of pytest-xdist',
    'flake8': 'test_flake8.py runs python -m flake8',
    'flake8-builtins': 'a flake8 plugin (the ament_flake8 set)',
    'flake8-comprehensions': 'a flake8 plugin',
    'flake8-docstrings': 'a flake8 plugin (test_pep257.py)',
    'flake8-import-order': 'a flake8 plugin',
    'flake8-quotes': 'a flake8 plugin',
    'pydocstyle': 'flake8-docstrings runs it',
    'colcon-core': 'test_packaging.py runs python -m colcon',
    'colcon-ros': 'the ament_python build of colcon',
    'ament_flake8': 'the ROS-side name of the flake8 check',
    'ament_pep257': 'the ROS-side name of the pep257 check',
}


def _top_imports(root):
    """Return ``{top-level module: [files]}`` of the absolute imports under ``root``."""
    found = {}
    for folder, _, files in os.walk(os.path.join(REPO, root)):
        for name in files:
            if not name.endswith('.py'):
                continue
            path = os.path.join(folder, name)
            with open(path, encoding='utf-8') as stream:
                tree = ast.parse(stream.read(), path)
            for node in ast.walk(tree):
                if isinstance(node, ast.Import):
                    names = [alias.name for alias in node.names]
                elif isinstance(node, ast.ImportFrom) and node.level == 0:
                    names = [node.module]
                else:
                    continue
                for module in names:
                    found.setdefault(module.split('.')[0], []).append(
                        os.path.relpath(path, REPO))
    return found


def _local_modules(*roots):
    """Modules the tests and benchmarks import from their own folders (``floor``...)."""
    return {name[:-3] for root in roots for name in os.listdir(os.path.join(REPO, root))
            if name.endswith('.py')}


def _third_party(imports, local=()):
    return {name: files for name, files in imports.items()
            if name not in sys.stdlib_module_names and name != 'flexarm_ros'
            and name not in local}


def _requirement_name(text):
    return re.split(r'[<>=!~;\[ ]', text, maxsplit=1)[0].strip()


def _normalized(name):
    return re.sub(r'[-_.]+', '-', name).lower()


@pytest.fixture(scope='module')
def setup_kwargs():
    """Return the keyword arguments setup.py passes to ``setup()`` (with the ROS wheels)."""
    import setuptools
    captured = {}
    saved = setuptools.setup, os.environ.pop('FLEXARM_NO_ROS_WHEELS', None), os.getcwd()
    setuptools.setup = lambda **kwargs: captured.update(kwargs)
    try:
        os.chdir(REPO)
        runpy.run_path(os.path.join(REPO, 'setup.py'))
    finally:
        setuptools.setup = saved[0]
        if saved[1] is not None:
            os.environ['FLEXARM_NO_ROS_WHEELS'] = saved[1]
        os.chdir(saved[2])
    return captured


@pytest.fixture(scope='module')
def package_xml():
    """``{tag: set of keys}`` of package.xml's dependencies."""
    root = ET.parse(os.path.join(REPO, 'package.xml')).getroot()
    return {tag: {e.text.strip() for e in root.findall(tag)}
            for tag in ('exec_depend', 'test_depend')}


def _installs(kwargs):
    return {_requirement_name(r) for r in kwargs['install_requires']}


def _test_extra(kwargs):
    return {_requirement_name(r) for r in kwargs['extras_require']['test']}


def test_every_package_import_is_declared_in_setup_py_and_package_xml(
        setup_kwargs, package_xml):
    imports = _third_party(_top_imports('flexarm_ros'))
    for name, (pip, extra) in OPTIONAL.items():
        assert pip in {_requirement_name(r) for r in setup_kwargs['extras_require'][extra]}, \
            f'{name}: {pip} is not in the {extra} extra'
        imports.pop(name, None)
    unknown = {name: files[:3] for name, files in imports.items() if name not in RUNTIME}
    assert not unknown, f'imports without a row in RUNTIME (declare them): {unknown}'
    installs = _installs(setup_kwargs)
    for name in imports:
        pip, rosdep = RUNTIME[name]
        assert pip in installs, f'{name}: {pip} is not in install_requires'
        assert rosdep in package_xml['exec_depend'], f'{name}: no <exec_depend>{rosdep}'


def test_every_test_and_bench_import_is_declared(setup_kwargs, package_xml):
    local = _local_modules('test', 'bench')
    imports = _third_party(_top_imports('test'), local)
    imports.update(_third_party(_top_imports('bench'), local))
    for name in OPTIONAL:  # the tests of an optional feature skip without it
        imports.pop(name, None)
    known = {**RUNTIME, **TESTING}
    unknown = {name: files[:3] for name, files in imports.items()
               if name not in known and name not in BUILD}
    assert not unknown, f'imports without a row in RUNTIME or TESTING: {unknown}'
    with open(os.path.join(REPO, 'pyproject.toml'), encoding='utf-8') as stream:
        build = re.search(r'^requires = \[(.*)\]$', stream.read(), re.MULTILINE).group(1)
    assert BUILD <= {_requirement_name(r.strip(' "\'')) for r in build.split(',')}, build
    imports = {name: files for name, files in imports.items() if name not in BUILD}
    pip_ok = _installs(setup_kwargs) | _test_extra(setup_kwargs)
    keys_ok = package_xml['exec_depend'] | package_xml['test_depend']
    for name in imports:
        pip, rosdep = known[name]
        assert pip in pip_ok, f'{name}: {pip} is neither installed nor in the test extra'
        assert rosdep in keys_ok, f'{name}: no <exec_depend> or <test_depend> {rosdep}'


def test_nothing_is_declared_that_nothing_imports(setup_kwargs, package_xml):
    package = _third_party(_top_imports('flexarm_ros'))
    for name in OPTIONAL:
        package.pop(name, None)
    local = _local_modules('test', 'bench')
    tests = {**_third_party(_top_imports('test'), local),
             **_third_party(_top_imports('bench'), local)}
    for name in BUILD | set(OPTIONAL):
        tests.pop(name, None)
    runtime_pip = {RUNTIME[n][0] for n in package}
    runtime_keys = {RUNTIME[n][1] for n in package}
    test_pip = {({**RUNTIME, **TESTING})[n][0] for n in tests}
    test_keys = {({**RUNTIME, **TESTING})[n][1] for n in tests}
    unused = {
        'install_requires': _installs(setup_kwargs) - runtime_pip - set(NOT_IMPORTED),
        'extras test': _test_extra(setup_kwargs) - test_pip - set(NOT_IMPORTED),
        'exec_depend': package_xml['exec_depend'] - runtime_keys - set(NOT_IMPORTED),
        'test_depend': package_xml['test_depend'] - test_keys - set(NOT_IMPORTED),
    }
    assert not any(unused.values()), f'declared but never imported: {unused}'


def test_the_ros_extra_is_the_ros_wheels(setup_kwargs):
    ros = {_requirement_name(r) for r in setup_kwargs['extras_require']['ros']}
    assert {pip for pip, _ in RUNTIME.values() if pip.startswith('ros-')} <= ros
    assert ros <= _installs(setup_kwargs)


def _requires_closure(dist):
    """Return the names of ``dist`` and of all it requires, recursively (as installed)."""
    seen, todo = set(), [dist]
    while todo:
        name = _normalized(todo.pop())
        if name in seen:
            continue
        seen.add(name)
        try:
            requires = importlib.metadata.requires(name) or []
        except importlib.metadata.PackageNotFoundError:
            continue
        todo.extend(_requirement_name(r) for r in requires if 'extra ==' not in r)
    return seen


@pytest.fixture(scope='module')
def distributions():
    """Return ``{module: [installed distributions]}``."""
    return importlib.metadata.packages_distributions()


@pytest.mark.parametrize('module', sorted({**RUNTIME, **TESTING}))
def test_the_declared_requirement_brings_the_module(module, distributions):
    """The installed distribution of each module is the declared one or among its requirements."""
    pip, _ = {**RUNTIME, **TESTING}[module]
    providers = distributions.get(module)
    if not providers:
        pytest.skip(f'{module} is not installed')
    closure = _requires_closure(pip)
    assert {_normalized(p) for p in providers} & closure, (module, providers, pip)

"""
Import every module of ``flexarm_ros.core`` with rclpy made unimportable.

The core must run without ROS. The modules are found with pkgutil when the
test runs, and the test fails if it finds none, so it cannot pass vacuously.
"""

import json
import os
import pkgutil
import subprocess
import sys
import textwrap

import pytest

#: No numba kernel runs here, in this process or in the processes it starts: the
#: module does not wait for the session's warm-up (conftest.py).
pytestmark = pytest.mark.no_kernels

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CORE_DIR = os.path.join(REPO, 'flexarm_ros', 'core')
BLOCKED = ['rclpy', 'rosidl_runtime_py']

# Runs in a fresh interpreter: block the ROS modules first, then import.
_CHILD = textwrap.dedent("""
    import importlib
    import importlib.abc
    import json
    import sys
    import traceback

    BLOCKED = set(json.loads(sys.argv[1]))
    MODULES = json.loads(sys.argv[2])
    attempts = []

    class BlockROS(importlib.abc.MetaPathFinder):
        def find_spec(self, fullname, path=None, target=None):
            if fullname.partition('.')[0] in BLOCKED:
                attempts.append(fullname)
                raise ImportError(f'{fullname} is blocked: the core must not need ROS')
            return None

    sys.meta_path.insert(0, BlockROS())
    try:
        import rclpy  # noqa: F401
    except ImportError:
        blocker_works = True
    else:
        blocker_works = False
    attempts.clear()

    errors = {}
    attempted_by = {}
    for name in MODULES:
        before = len(attempts)
        try:
            importlib.import_module(name)
        except BaseException:
            errors[name] = traceback.format_exc()
        if len(attempts) > before:
            attempted_by[name] = attempts[before:]
    import flexarm_ros
    loaded = sorted(m for m in sys.modules if m.partition('.')[0] in BLOCKED)
    print(json.dumps({
        'blocker_works': blocker_works,
        'package_file': flexarm_ros.__file__,
        'errors': errors,
        'attempted_by': attempted_by,
        'loaded': loaded,
    }))
""")


def discover_core_modules(core_dir=CORE_DIR, prefix='flexarm_ros.core.'):
    """
    List the modules and subpackages under ``core_dir`` without importing them.

    Returns the sorted dotted names, packages before their contents.
    """
    names = []
    for info in pkgutil.iter_modules([core_dir], prefix):
        names.append(info.name)
        if info.ispkg:
            sub = os.path.join(core_dir, info.name.rpartition('.')[2])
            names.extend(discover_core_modules(sub, info.name + '.'))
    return sorted(names)


def test_discovery_finds_core_modules():
    assert os.path.isdir(CORE_DIR), f'{CORE_DIR} does not exist'
    modules = discover_core_modules()
    assert modules, f'no modules found under {CORE_DIR}'


@pytest.mark.slow
def test_core_imports_without_rclpy():
    modules = discover_core_modules()
    assert modules, f'no modules found under {CORE_DIR}: nothing to check'
    modules = ['flexarm_ros.core'] + modules
    proc = subprocess.run(
        [sys.executable, '-c', _CHILD, json.dumps(BLOCKED), json.dumps(modules)],
        cwd=REPO, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, f'child failed:\n{proc.stdout}\n{proc.stderr}'
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result['blocker_works'], 'rclpy could still be imported: the blocker is broken'
    package_dir = os.path.dirname(os.path.abspath(result['package_file']))
    assert package_dir == os.path.join(REPO, 'flexarm_ros'), package_dir
    assert not result['errors'], 'core modules failed to import without ROS:\n' + '\n'.join(
        f'--- {name}\n{tb}' for name, tb in result['errors'].items())
    assert not result['attempted_by'], (
        f'core modules tried to import ROS modules: {result["attempted_by"]}')
    assert not result['loaded'], f'ROS modules loaded by the core: {result["loaded"]}'


#: The modules of the processes that run no kernel (the recorder, the injector,
#: flexarm-replay) and the layers they build on: none may load numba, which cost
#: every such process about a second of CPU at its start.
NUMBA_FREE = ['flexarm_ros.core.names', 'flexarm_ros.core.scenario', 'flexarm_ros.schema',
              'flexarm_ros.contract.codec', 'flexarm_ros.contract.diagnostics',
              'flexarm_ros.contract.topics', 'flexarm_ros.bag', 'flexarm_ros.replay',
              'flexarm_ros.cli.replay', 'flexarm_ros.nodes.events', 'flexarm_ros.nodes.common',
              'flexarm_ros.nodes.injector', 'flexarm_ros.nodes.recorder']

_NUMBA_CHILD = textwrap.dedent("""
    import importlib
    import json
    import sys

    for name in json.loads(sys.argv[1]):
        importlib.import_module(name)
        if 'numba' in sys.modules:
            print(json.dumps(name))
            break
    else:
        importlib.import_module('flexarm_ros.core.observer')  # the check itself can see numba
        print(json.dumps(None if 'numba' in sys.modules else 'the check'))
""")


def test_the_processes_that_run_no_kernel_do_not_load_numba():
    proc = subprocess.run([sys.executable, '-c', _NUMBA_CHILD, json.dumps(NUMBA_FREE)],
                          cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, f'child failed:\n{proc.stdout}\n{proc.stderr}'
    first = json.loads(proc.stdout.strip().splitlines()[-1])
    assert first is None, f'numba was loaded by importing {first} (or the check is broken)'

"""
Pytest configuration shared by the flexarm_ros tests.

Under pytest-xdist (``-n 3 --dist loadfile``, as CI runs it) each worker gets
a DDS domain of its own, next to the session's (:func:`worker_domain`): the
graphs of test files running at once then cannot see each other's nodes,
whatever their namespaces. The session starts
``python -m flexarm_ros.core.warmup`` once, in the background, before any
test runs; the first test of each module that calls into the numeric core
waits for it (``numba_kernels``), so that the kernels are compiled once, in
parallel, and the node processes the tests start load them from the same
``NUMBA_CACHE_DIR`` instead of compiling. The modules that run no kernel
(``no_kernels``, and the style checks) come first and run meanwhile; the
longest of the others (:data:`LONG_FIRST`) follow, so that none of them is
left running alone at the end. xdist hands the modules out in this order
(its own reordering by number of tests is turned off).
"""

import fcntl
import os
import subprocess
import sys
import tempfile

import pytest

#: Environment variable naming the file the warm-up holds locked while it compiles.
WARMUP_LOCK = 'FLEXARM_TEST_WARMUP_LOCK'

#: The modules that take a worker 10 s or more (in a clean-clone run; the first two 75-85
#: s), longest first: handed out right after the modules that need no kernel, so that the
#: short ones even out the workers' ends.
LONG_FIRST = ('test_orchestrator.py', 'test_replay.py', 'test_campaign.py',
              'test_cli_analyze_plot.py', 'test_node_signals.py', 'test_bag_series.py',
              'test_node_common.py', 'test_orchestrator_processes.py', 'test_node_injector.py',
              'test_graph_lockstep.py', 'test_campaign_residual.py', 'test_animation.py',
              'test_bench_floor.py')


def worker_domain(environ):
    """
    Give an xdist worker ``gwN`` the domain N after the session's; return it (None: no worker).

    The session's domain is ``ROS_DOMAIN_ID`` or, as ``ros_helpers.isolate_dds``
    picks it, ``1 + pid % 101``; the result stays within 1..101.
    """
    worker = environ.get('PYTEST_XDIST_WORKER', '')
    if not worker.startswith('gw'):
        return None
    base = int(environ.get('ROS_DOMAIN_ID') or 1 + os.getppid() % 101)
    domain = 1 + (base - 1 + int(worker[2:])) % 101
    environ['ROS_DOMAIN_ID'] = str(domain)
    return domain


def pytest_configure(config):
    """Register the markers; start the warm-up once per session (in xdist's controller)."""
    config.addinivalue_line(
        'markers', 'linter: style checks (flake8, pep257), as ament_flake8/ament_pep257 do')
    config.addinivalue_line(
        'markers', 'slow: tests that take seconds or more; run by default')
    config.addinivalue_line(
        'markers', 'no_kernels: runs no numba kernel (here or in the processes it starts): '
        'does not wait for the warm-up')
    if getattr(config.option, 'loadscopereorder', None):
        # xdist (since 3.5) hands the modules out by their number of tests unless told not
        # to (--no-loadscope-reorder, since 3.8): it would put the style checks, two tests,
        # last, and keep every worker waiting on the warm-up at the start
        config.option.loadscopereorder = False
    if worker_domain(os.environ) is not None or WARMUP_LOCK in os.environ:
        return
    fd, path = tempfile.mkstemp(prefix='flexarm-warmup-', suffix='.lock')
    fcntl.flock(fd, fcntl.LOCK_EX)
    # the warm-up inherits the locked file: the lock goes with its end (or its death)
    proc = subprocess.Popen([sys.executable, '-m', 'flexarm_ros.core.warmup'],
                            pass_fds=[fd], stdout=subprocess.DEVNULL)
    os.close(fd)
    config.flexarm_warmup = (path, proc)
    os.environ[WARMUP_LOCK] = path


def pytest_unconfigure(config):
    """Wait for the warm-up (it ends on its own) and remove its lock file."""
    path, proc = getattr(config, 'flexarm_warmup', (None, None))
    if proc is not None:
        proc.wait()
        os.unlink(path)


def _needs_no_kernels(item):
    return any(item.get_closest_marker(name) for name in ('linter', 'no_kernels'))


def module_order(items):
    """
    Return the sort key of a test: the modules that need no kernel first, then LONG_FIRST.

    The others keep their order, and so do the tests within a module.
    """
    free = {}
    for item in items:
        free[item.module] = free.get(item.module, True) and _needs_no_kernels(item)

    def key(item):
        name = os.path.basename(str(item.fspath))
        return (not free[item.module],
                LONG_FIRST.index(name) if name in LONG_FIRST else len(LONG_FIRST))
    return key


def pytest_collection_modifyitems(session, config, items):
    """
    Put the modules that need no kernel first, so that they run while the warm-up compiles.

    Under xdist every worker sorts its collection alike, and ``--dist
    loadfile`` hands the modules out in this order.
    """
    items.sort(key=module_order(items))  # a stable sort


@pytest.fixture(scope='session')
def numba_kernels():
    """Wait until the session's warm-up has compiled the kernels; return its exit status."""
    path = os.environ.get(WARMUP_LOCK)
    if not path or not os.path.exists(path):
        return None
    with open(path, 'rb') as stream:
        fcntl.flock(stream, fcntl.LOCK_SH)
        fcntl.flock(stream, fcntl.LOCK_UN)
    return 0


@pytest.fixture(scope='module', autouse=True)
def compiled_kernels(request):
    """
    Wait for the warm-up before a module's first test, unless none of its tests runs a kernel.

    Module-scoped and autouse, it comes before the module's other fixtures,
    some of which run the simulator. Style checks (``linter``) and modules
    marked ``no_kernels`` run at once.
    """
    items = [item for item in request.session.items if item.module is request.module]
    if not all(_needs_no_kernels(item) for item in items):
        request.getfixturevalue('numba_kernels')


def plain(value):
    """Return ``value`` with numpy scalars as Python numbers, in lists, tuples and dicts too."""
    if isinstance(value, (list, tuple)):
        return type(value)(plain(v) for v in value)
    if isinstance(value, dict):
        return {plain(k): plain(v) for k, v in value.items()}
    return value.item() if hasattr(value, 'item') and hasattr(value, 'dtype') else value


@pytest.fixture
def record_property(record_property):
    """Pytest's ``record_property`` with plain values, which xdist can send to its controller."""
    def record(name, value):
        record_property(name, plain(value))
    return record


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

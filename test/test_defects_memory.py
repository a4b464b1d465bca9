"""
Regression tests of defect 10 of issue 9: huge runs are refused before allocation.

``dt = 1e-5`` over ``duration = 3600`` needs about 93 GB of series; the
simulator estimates that before allocating and refuses with a message that
names dt, the duration, the estimate and the limit.
"""

import numpy as np
import pytest

from flexarm_ros.cli.sim import main as sim_main
from flexarm_ros.core import simulator
from flexarm_ros.core.scenario import apply_overrides, load_scenario
from flexarm_ros.core.simulator import (
    check_series_memory, MEMORY_LIMIT_ENV, MemoryLimitError, series_bytes, Simulation)


def test_series_bytes_counts_every_series():
    # 32 float64 columns, flag int8 and dls bool per sample.
    assert series_bytes(1) == 32 * 8 + 2
    run = Simulation.from_scenario(apply_overrides(load_scenario('nominal'),
                                                   ['duration=0.01'])).run()
    assert sum(np.asarray(v).nbytes for v in run.values()) == series_bytes(10)


def test_huge_run_refused_before_allocation(monkeypatch, capsys):
    monkeypatch.delenv(MEMORY_LIMIT_ENV, raising=False)
    monkeypatch.setattr(simulator, 'available_memory', lambda: 12e9)

    zeros = np.zeros

    def no_allocation(shape, *args, **kwargs):
        assert np.prod(shape) < 10 ** 6, 'allocated'
        return zeros(shape, *args, **kwargs)
    monkeypatch.setattr(simulator.np, 'zeros', no_allocation)
    status = sim_main(['nominal', '-p', 'dt=1e-5', '-p', 'duration=3600', '--quiet'])
    err = capsys.readouterr().err
    assert status == 2
    assert 'dt = 1e-05 s over duration = 3600 s is 360000000 samples' in err
    assert 'about 92.9 GB' in err and 'the limit is 6 GB (50% of the available 12 GB' in err
    assert 'Traceback' not in err


def test_run_itself_checks_before_allocating(monkeypatch):
    monkeypatch.setenv(MEMORY_LIMIT_ENV, '1000')
    sim = Simulation.from_scenario(load_scenario('nominal'))
    with pytest.raises(MemoryLimitError, match='set by FLEXARM_MAX_SERIES_BYTES'):
        sim.run()


def test_the_limit_can_be_set_or_lifted(monkeypatch):
    monkeypatch.setenv(MEMORY_LIMIT_ENV, '1e6')
    with pytest.raises(MemoryLimitError, match='the limit is 0.001 GB'):
        check_series_memory(10_000, 1e-3)
    assert check_series_memory(1000, 1e-3) == series_bytes(1000)
    monkeypatch.setenv(MEMORY_LIMIT_ENV, '0')
    assert check_series_memory(10 ** 9, 1e-5) == series_bytes(10 ** 9)
    monkeypatch.setenv(MEMORY_LIMIT_ENV, 'lots')
    with pytest.raises(MemoryLimitError, match='expected a number of bytes'):
        check_series_memory(10, 1e-3)


def test_available_memory_is_positive():
    avail = simulator.available_memory()
    assert avail is None or avail > 0


def test_flexarm_analyze_refuses_a_rerun_over_the_limit(tmp_path, monkeypatch, capsys):
    pytest.importorskip('flexarm_ros.bag')
    from flexarm_ros.cli.analyze import main as analyze_main
    bag = str(tmp_path / 'run.mcap')
    assert sim_main(['nominal', '-p', 'duration=0.5', '--quiet', '--record', bag]) == 0
    monkeypatch.setenv(MEMORY_LIMIT_ENV, '10000')
    capsys.readouterr()
    assert analyze_main([bag, '--quiet']) == 2
    err = capsys.readouterr().err
    assert 'the re-run: dt = 0.001 s over duration = 0.5 s is 500 samples' in err

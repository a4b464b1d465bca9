"""
``python -m flexarm_ros.core.warmup``: each group compiles the kernels its callers use.

A fresh interpreter runs the groups one after the other and counts the
compiled signatures of the nodes' and the offline loops' kernels before and
after each. The session's own warm-up (``conftest.py``) has filled the cache
by then, so the groups load rather than compile: what is checked is which
kernels each leaves ready, for the types those callers pass.
"""

import json
import subprocess
import sys
import textwrap

import pytest

from flexarm_ros.core import warmup

KERNELS = {
    'observer': ['observer._observer_record_step'],
    'plant': ['plant._plant_record_step', 'plant._sense_record', 'controller.pd_law',
              'monitor.monitor_update'],
    'residual': ['residual.residual_step', 'isolation.isolation_update',
                 'residual.residual_series', 'isolation.isolation_series'],
    'loops': ['simulator.run_loop', 'analysis.analysis_loop', 'observer.observer_step'],
    'markers': ['model.point'],
}

_CHILD = textwrap.dedent("""
    import importlib
    import json
    import sys

    from flexarm_ros.core import warmup

    kernels = json.loads(sys.argv[1])

    def count():
        out = {}
        for names in kernels.values():
            for name in names:
                module, attr = name.split('.')
                kernel = getattr(importlib.import_module('flexarm_ros.core.' + module), attr)
                out[name] = len(kernel.signatures)
        return out

    steps = [count()]
    for group in warmup.GROUPS:
        warmup.compile_group(group)
        steps.append(count())
    print(json.dumps(steps))
""")


def test_each_group_leaves_its_kernels_compiled():
    assert list(warmup.GROUPS) == list(KERNELS)  # in an order that AFTER allows
    proc = subprocess.run([sys.executable, '-c', _CHILD, json.dumps(KERNELS)],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    steps = json.loads(proc.stdout)
    assert all(n == 0 for n in steps[0].values()), steps[0]
    done = set()
    for group, after in zip(KERNELS, steps[1:]):
        done |= set(KERNELS[group])
        assert all(after[name] >= 1 for name in done), (group, after)


def test_one_group_from_the_command_line(capsys):
    assert warmup.main(['--group', 'plant']) == 0
    assert capsys.readouterr().out.startswith('warmup: plant in ')
    with pytest.raises(SystemExit):
        warmup.main(['--group', 'nope'])


def test_main_starts_each_group_once_its_dependencies_are_done(monkeypatch, capsys):
    """The groups start as soon as the groups they wait for (AFTER) have ended."""
    events = []

    class FakeProcess:
        def __init__(self, command):
            self.name = command[-1]
            self.polls = 0
            events.append(('start', self.name))

        def poll(self):
            self.polls += 1
            # the observer and the residual detector take longer, as they do
            if self.polls < {'observer': 3, 'residual': 5}.get(self.name, 1):
                return None
            if ('end', self.name) not in events:
                events.append(('end', self.name))
            return 0

        def wait(self):
            return 0
    monkeypatch.setattr(warmup.subprocess, 'Popen', FakeProcess)
    monkeypatch.setattr(warmup.time, 'sleep', lambda seconds: None)
    assert warmup.main([]) == 0
    starts = [name for kind, name in events if kind == 'start']
    assert sorted(starts) == sorted(warmup.GROUPS) and len(starts) == len(set(starts))
    assert starts[:2] == ['observer', 'plant']  # at once: the first poll of each
    for name, after in warmup.AFTER.items():
        begun = events.index(('start', name))
        assert all(events.index(('end', dep)) < begun for dep in after), (name, events)
    # the residual group starts while the observer still runs, after the plant's
    assert events.index(('start', 'residual')) < events.index(('end', 'observer'))
    # the loops wait for the kernels they call, not for the residual detector's
    assert set(warmup.AFTER['loops']) == {'observer', 'plant'}
    assert events.index(('start', 'loops')) < events.index(('end', 'residual'))
    assert capsys.readouterr().out.startswith('warmup: done in ')


def test_main_fails_when_a_group_fails(monkeypatch):
    class Failing:
        def __init__(self, command):
            self.name = command[-1]

        def poll(self):
            return 1 if self.name == 'plant' else 0

        def wait(self):
            return 0
    monkeypatch.setattr(warmup.subprocess, 'Popen', Failing)
    monkeypatch.setattr(warmup.time, 'sleep', lambda seconds: None)
    assert warmup.main([]) == 1


def test_skip_leaves_a_group_out(monkeypatch):
    started = []

    class Done:
        def __init__(self, command):
            started.append(command[-1])

        def poll(self):
            return 0

        def wait(self):
            return 0
    monkeypatch.setattr(warmup.subprocess, 'Popen', Done)
    monkeypatch.setattr(warmup.time, 'sleep', lambda seconds: None)
    assert warmup.main(['--skip', 'residual']) == 0
    # the loops do not wait for it; the markers do, and a group skipped counts as done
    assert sorted(started) == ['loops', 'markers', 'observer', 'plant']

"""The order in which the suite's modules are handed to the xdist workers (``conftest.py``)."""

import os

from conftest import _needs_no_kernels, LONG_FIRST
import pytest

pytestmark = pytest.mark.no_kernels

HERE = os.path.dirname(os.path.abspath(__file__))


def test_the_long_modules_named_exist():
    assert len(set(LONG_FIRST)) == len(LONG_FIRST)
    missing = [name for name in LONG_FIRST if not os.path.isfile(os.path.join(HERE, name))]
    assert not missing, f'LONG_FIRST names modules that are gone: {missing}'


def test_the_session_runs_the_free_modules_then_the_long_ones(request):
    modules = []
    for item in request.session.items:
        name = os.path.basename(str(item.fspath))
        if not modules or modules[-1][0] != name:
            modules.append((name, []))
        modules[-1][1].append(item)
    names = [name for name, _ in modules]
    assert len(set(names)) == len(names), 'a module split in two'
    free = [all(_needs_no_kernels(item) for item in items) for _, items in modules]
    # every free module before any other
    assert free == sorted(free, reverse=True), names
    # then the long ones among those collected, in LONG_FIRST's order
    others = [name for name, is_free in zip(names, free) if not is_free]
    long_ones = [name for name in LONG_FIRST if name in others]
    assert others[:len(long_ones)] == long_ones, others

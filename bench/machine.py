"""
The machine's busy core-seconds, for the benchmarks that start processes of their own.

Forked node processes and Dask's forked workers are not the benchmark's
children, so ``resource`` does not count them; ``/proc/stat`` counts the
whole machine (anything else running meanwhile too).
"""

import os


def busy_core_seconds():
    """Busy core-seconds since boot: user nice system irq softirq steal (all but idle, iowait)."""
    with open('/proc/stat', encoding='ascii') as stream:
        fields = [int(v) for v in stream.readline().split()[1:9]]
    return (sum(fields) - fields[3] - fields[4]) / os.sysconf('SC_CLK_TCK')

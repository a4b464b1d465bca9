#!/usr/bin/env python3
"""
The speed of this machine at this moment: CPU seconds of a fixed pure-Python loop.

The machines here are shared and their speed moves (by up to 1.5x within an
hour here); CI timings taken at different moments compare only beside this
figure. Prints the best of three runs of ``10**7`` integer additions.

Usage::

    python bench/cpu_speed.py
"""

import time


def loop_seconds(n=10 ** 7):
    """Return the CPU seconds of ``n`` additions in a Python loop."""
    start = time.process_time()
    total = 0
    for i in range(n):
        total += i
    return time.process_time() - start


if __name__ == '__main__':
    print(f'python loop of 1e7 additions: {min(loop_seconds() for _ in range(3)):.3f} s CPU')

#!/usr/bin/env python3
"""
The speed of this machine at this moment: CPU seconds of a fixed pure-Python loop.

The machines here are shared and their speed moves (by up to 1.5x within an
hour here); CI timings taken at different moments compare only beside this
figure. Prints the CPU seconds of one run of ``10**7`` integer additions at
module scope (global variables, as the README's CI table took it; inside a
function the same loop takes about 40 % of that).

Usage::

    python bench/cpu_speed.py
"""

import time

start = time.process_time()
total = 0
for i in range(10 ** 7):
    total += i
print(f'python loop of 1e7 additions at module scope: {time.process_time() - start:.3f} s CPU')

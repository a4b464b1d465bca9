"""
What the forkserver of the node processes imports before it forks the first one.

The node modules (rclpy, numpy, numba and the numeric core with them) and
numba's compiler target, initialised (which imports scipy.linalg): what a
node process started from scratch spends most of its start on
(:mod:`flexarm_ros.orchestrator.forked`). No rclpy context, no thread and no
kernel: each forked node loads its kernels itself, from numba's cache.
"""

import importlib

from numba.core.registry import cpu_target

from flexarm_ros.orchestrator.graph import NODES

for _spec in NODES.values():
    importlib.import_module(_spec.module)
cpu_target.target_context.refresh()
cpu_target.typing_context.refresh()

"""
What the forkserver of the node processes imports before it forks the first one.

numpy, numba and the numeric core, and numba's compiler target initialised
(which imports scipy.linalg): most of what a node process started from
scratch spends its start on (:mod:`flexarm_ros.orchestrator.forked`). Not
rclpy: loading its libraries starts the threads of the LTTng tracing library
(``ust_listener_thread``), and a process that forks with threads running hands
its children whatever locks they held; each forked node imports rclpy itself.
Nothing here starts a thread but the BLAS thread pools of numpy and scipy
(OpenBLAS, which handles a fork: ``pthread_atfork``), creates an rclpy
context or loads a kernel: each forked node loads its kernels from numba's
cache.
"""

import importlib
import pkgutil

from numba.core.registry import cpu_target

import flexarm_ros.core

for _module in pkgutil.iter_modules(flexarm_ros.core.__path__):
    importlib.import_module(f'flexarm_ros.core.{_module.name}')
cpu_target.target_context.refresh()
cpu_target.typing_context.refresh()

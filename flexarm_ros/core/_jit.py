"""
The JIT decorator of the numeric core.

Every kernel of the core is a plain Python function on floats and small numpy
arrays, compiled with numba's ``njit`` and cached on disk. ``NUMBA_DISABLE_JIT=1``
runs the same functions as pure Python (the benchmark measures both).

numba's on-disk cache is keyed by each function's own source file only: a
cached kernel that calls a kernel of another, since edited, module would keep
the old code. The cache therefore lives in a directory named after a hash of
the core sources that hold kernels (those importing this module) and of the
core modules they import from (their constants), under
``$NUMBA_CACHE_DIR`` when set, else under the user's cache directory
(``$XDG_CACHE_HOME`` or ``~/.cache``). This also keeps caching working when the
package is installed read-only.
"""

import hashlib
import os
import re

import numba

__all__ = ['CACHE_DIR', 'njit']


def _cache_dir():
    here = os.path.dirname(os.path.abspath(__file__))
    digest = hashlib.sha1(numba.__version__.encode())
    sources = {}
    for name in sorted(os.listdir(here)):
        if name.endswith('.py'):
            with open(os.path.join(here, name), 'rb') as stream:
                sources[name] = stream.read()
    kernels = {name for name, source in sources.items() if b'from ._jit import' in source}
    # and the modules they import from (the kernels' constants: names, parameters)
    used = {m.decode() + '.py' for name in kernels
            for m in re.findall(rb'^from \.(\w+) import', sources[name], re.MULTILINE)}
    for name in sorted(kernels | used | {'_jit.py'}):
        if name in sources:
            digest.update(name.encode() + b'\0' + sources[name])
    base = os.environ.get('NUMBA_CACHE_DIR') or os.path.join(
        os.environ.get('XDG_CACHE_HOME') or os.path.join(os.path.expanduser('~'), '.cache'),
        'flexarm_ros')
    return os.path.join(base, 'numba-' + digest.hexdigest()[:16])


CACHE_DIR = _cache_dir()
numba.config.CACHE_DIR = CACHE_DIR


def njit(func=None, **kwargs):
    """``numba.njit`` with on-disk caching, usable with or without arguments."""
    kwargs.setdefault('cache', True)
    if func is None:
        return lambda f: numba.njit(**kwargs)(f)
    return numba.njit(**kwargs)(func)

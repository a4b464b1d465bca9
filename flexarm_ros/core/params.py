"""
Parameters of the Flexarm model, PD controller, observer and monitor.

The numbers live in ``config/flexarm.yaml``, a ROS 2 parameter file keyed by the
``/**`` wildcard so that every node of the suite reads the same values. This
module reads that file without ROS and turns the model section into
:class:`FlexarmParams`, a named tuple of floats that the jitted numeric kernels
take as their parameter argument.
"""

from collections import namedtuple
import copy
import math
import os
import threading

import numpy as np
import yaml

from flexarm_ros.core.yamlsafe import safe_load

__all__ = [
    'PARAMS_DTYPE',
    'CONFIG_DIR',
    'DEFAULT_CONFIG',
    'FlexarmParams',
    'MODEL_KEYS',
    'NONNEGATIVE_MODEL_KEYS',
    'POSITIVE_MODEL_KEYS',
    'ParameterError',
    'load_config',
    'model_params',
    'params_record',
    'params_scalar',
]

_HERE = os.path.dirname(os.path.abspath(__file__))


def _find_config_dir():
    """Locate ``config/``: the source tree, then the installed share directory."""
    candidates = [
        os.path.join(_HERE, '..', '..', 'config'),
        os.path.join(_HERE, '..', 'config'),
    ]
    prefix = os.environ.get('AMENT_PREFIX_PATH', '')
    for entry in [p for p in prefix.split(os.pathsep) if p]:
        candidates.append(os.path.join(entry, 'share', 'flexarm_ros', 'config'))
    import sys
    candidates.append(os.path.join(sys.prefix, 'share', 'flexarm_ros', 'config'))
    for cand in candidates:
        if os.path.isfile(os.path.join(cand, 'flexarm.yaml')):
            return os.path.normpath(cand)
    return os.path.normpath(candidates[0])


CONFIG_DIR = _find_config_dir()
DEFAULT_CONFIG = os.path.join(CONFIG_DIR, 'flexarm.yaml')


class ParameterError(ValueError):
    """A parameter file or a parameter value is invalid."""


#: Model parameters as written in the YAML file, with their SI units.
MODEL_KEYS = {
    'l1': 'm', 'l2': 'm', 'J1': 'kg m^2', 'J2': 'kg m^2',
    'h1': '-', 'h2': '-', 'h3': '-',
    'dphi10': '1/m', 'dphi20': '1/m', 'phi1e': '-', 'phi2e': '-',
    'f1': 'Hz', 'f2': 'Hz', 'zeta1': '-', 'zeta2': '-',
}
#: Model parameters that must be > 0, and >= 0.
POSITIVE_MODEL_KEYS = ('l1', 'l2', 'J1', 'J2', 'f1', 'f2')
NONNEGATIVE_MODEL_KEYS = ('zeta1', 'zeta2')

#: Named tuple of floats consumed by the numba kernels. ``k1, k2`` are the modal
#: stiffnesses omega_i^2 and ``d1, d2`` the modal dampings 2 zeta_i omega_i.
FlexarmParams = namedtuple('FlexarmParams', [
    'l1', 'l2', 'J1', 'J2', 'h1', 'h2', 'h3',
    'dphi10', 'dphi20', 'phi1e', 'phi2e',
    'k1', 'k2', 'd1', 'd2',
])


#: numpy dtype of :func:`params_record`: one float64 field per :class:`FlexarmParams` field.
PARAMS_DTYPE = np.dtype([(name, np.float64) for name in FlexarmParams._fields])


def params_record(p):
    """
    Return ``p`` as a one-element structured array of :data:`PARAMS_DTYPE`.

    The kernels read ``p.l1`` and the other fields alike from a
    :class:`FlexarmParams` and from ``record[0]``. Passing a named tuple to a
    compiled function costs about 25 us of type inference per call; an array
    is recognized in well under one, so the per-sample calls of the nodes
    (:meth:`DriftObserver.step <flexarm_ros.core.observer.DriftObserver.step>`,
    :meth:`Plant.step <flexarm_ros.core.plant.Plant.step>`) pass this record.
    """
    return np.array([tuple(float(v) for v in p)], dtype=PARAMS_DTYPE)


def params_scalar(p):
    """
    Return ``p`` as one record of :data:`PARAMS_DTYPE` (a ``numpy.record``).

    The offline loops (:func:`~flexarm_ros.core.simulator.run_loop`,
    :func:`~flexarm_ros.core.analysis.analysis_loop`) take the model in this
    form: numba types it as the element of :func:`params_record`, so the
    kernels they share with the nodes are compiled once for one parameter
    type, not once for the named tuple and once for the record. Its fields
    read as attributes in plain Python too (``NUMBA_DISABLE_JIT=1``).
    """
    return params_record(p).view(np.recarray)[0]


#: Parsed parameter files by path, with the (mtime, size) they were read at.
_PARSED = {}
_PARSED_LOCK = threading.Lock()


def _parsed(path):
    """
    Return the YAML document of ``path``, parsed again only when the file changed.

    Every scenario that is validated reads the defaults (the injector's fire
    service validates each event as a scenario): parsing ``flexarm.yaml`` took
    most of that time. The document returned is the cached one: :func:`load_config`
    hands its callers a deep copy.
    """
    stat = os.stat(path)
    key = os.path.abspath(path)
    stamp = (stat.st_mtime_ns, stat.st_size)
    with _PARSED_LOCK:
        hit = _PARSED.get(key)
    if hit is not None and hit[0] == stamp:
        return hit[1]
    with open(path, 'r', encoding='utf-8') as stream:
        doc = safe_load(stream, source=path)
    with _PARSED_LOCK:
        _PARSED[key] = (stamp, doc)
    return doc


def load_config(path=None):
    """
    Read a Flexarm parameter file.

    Parameters
    ----------
    path : str, optional
        A ROS 2 parameter YAML file. Defaults to the package's ``flexarm.yaml``.

    Returns
    -------
    dict
        The ``ros__parameters`` mapping of the ``/**`` entry (or of the only
        entry), with the sections ``model``, ``controller``, ``observer`` and
        ``monitor`` as nested dicts.

    """
    path = DEFAULT_CONFIG if path is None else path
    try:
        doc = copy.deepcopy(_parsed(path))
    except OSError as exc:
        raise ParameterError(f'cannot read parameter file {path!r}: {exc}') from exc
    except yaml.YAMLError as exc:
        raise ParameterError(f'parameter file {path!r} is not valid YAML: {exc}') from exc
    if not isinstance(doc, dict) or not doc:
        raise ParameterError(f'parameter file {path!r}: expected a mapping of node names')
    entry = doc.get('/**')
    if entry is None:
        if len(doc) != 1:
            raise ParameterError(f"parameter file {path!r}: no '/**' entry")
        entry = next(iter(doc.values()))
    if not isinstance(entry, dict) or not isinstance(entry.get('ros__parameters'), dict):
        raise ParameterError(f"parameter file {path!r}: missing 'ros__parameters'")
    return entry['ros__parameters']


def model_params(values=None, **overrides):
    """
    Build :class:`FlexarmParams` from a ``model`` section.

    Parameters
    ----------
    values : dict, optional
        The model section (keys of :data:`MODEL_KEYS`). Defaults to the model
        section of the package's ``flexarm.yaml``.
    **overrides
        Individual values that replace those of ``values``.

    Raises
    ------
    ParameterError
        On an unknown or missing key, a non-finite number or a value out of
        its physical range; the message names the key.

    """
    if values is None:
        values = load_config()['model']
    merged = dict(values)
    merged.update(overrides)
    unknown = sorted(set(merged) - set(MODEL_KEYS))
    if unknown:
        raise ParameterError(f'model.{unknown[0]}: unknown model parameter')
    missing = sorted(set(MODEL_KEYS) - set(merged))
    if missing:
        raise ParameterError(f'model.{missing[0]}: missing model parameter')
    num = {}
    for key, val in merged.items():
        if isinstance(val, bool) or not isinstance(val, (int, float)):
            raise ParameterError(f'model.{key}: expected a number, got {val!r}')
        val = float(val)
        if not math.isfinite(val):
            raise ParameterError(f'model.{key}: must be finite, got {val!r}')
        if key in POSITIVE_MODEL_KEYS and val <= 0.0:
            raise ParameterError(f'model.{key}: must be > 0, got {val!r}')
        if key in NONNEGATIVE_MODEL_KEYS and val < 0.0:
            raise ParameterError(f'model.{key}: must be >= 0, got {val!r}')
        num[key] = val
    w1 = 2.0 * math.pi * num['f1']
    w2 = 2.0 * math.pi * num['f2']
    return FlexarmParams(
        l1=num['l1'], l2=num['l2'], J1=num['J1'], J2=num['J2'],
        h1=num['h1'], h2=num['h2'], h3=num['h3'],
        dphi10=num['dphi10'], dphi20=num['dphi20'],
        phi1e=num['phi1e'], phi2e=num['phi2e'],
        k1=w1 * w1, k2=w2 * w2,
        d1=2.0 * num['zeta1'] * w1, d2=2.0 * num['zeta2'] * w2,
    )

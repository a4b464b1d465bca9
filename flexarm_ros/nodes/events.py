"""
The plant's ``events`` parameter: a YAML (or JSON) list of scenario events.

Read with the scenario loader's rules (:func:`~flexarm_ros.core.scenario.scenario_from_dict`)
into the core's :class:`~flexarm_ros.core.perturbations.PerturbationSet`.
"""

import json

import yaml

from flexarm_ros.core.scenario import MAX_DURATION, scenario_from_dict
from flexarm_ros.core.yamlsafe import safe_load

__all__ = ['parse_events', 'read_events']

#: Longest ``events`` text read as JSON (longer ones go to the bounded YAML loader).
_MAX_JSON = 1 << 20


def read_events(text, what='events'):
    """
    Read a YAML (or JSON) list of events into plain Python data, not yet validated.

    Parameters
    ----------
    text : str
        The list; empty for none.
    what : str
        Name of the list in error messages.

    Returns
    -------
    object
        The parsed document (``[]`` for an empty text).

    Raises
    ------
    ValueError
        If the text is not YAML.

    """
    try:
        # JSON (what the injector and flexarm-run set) first: PyYAML takes ~3 ms per event
        data = json.loads(text) if len(text) <= _MAX_JSON else None
    except (ValueError, RecursionError):
        data = None
    if data is None:
        try:
            data = safe_load(text, source=what) if text.strip() else []
        except yaml.YAMLError as exc:
            detail = ' '.join(str(exc).split())
            raise ValueError(f'{what}: not valid YAML: {detail}') from None
    return [] if data is None else data


def parse_events(text):
    """
    Read the plant's ``events`` parameter: a YAML (or JSON) list of scenario events.

    Parameters
    ----------
    text : str
        The ``events`` list with the schema of the scenario files, e.g.
        ``'[{type: actuator_fault, start: 12, motor: 1, mode: efficiency,
        efficiency: 0.1}]'``; empty for none.

    Returns
    -------
    flexarm_ros.core.perturbations.PerturbationSet

    Raises
    ------
    ValueError
        If the text is not YAML or an event is invalid (the message names it).

    """
    # imported here: the injector and the recorder read events without loading the kernels
    from flexarm_ros.core.perturbations import perturbations_from_events
    data = read_events(text)
    scenario = scenario_from_dict(
        {'name': 'plant', 'duration': MAX_DURATION, 'initial_state': [0.0] * 8,
         'events': data}, source='parameter events')
    return perturbations_from_events(scenario.events)

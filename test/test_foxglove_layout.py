"""The shipped Foxglove layout: valid JSON that names only topics the graph publishes."""

import json
import os
import re

import pytest

from flexarm_ros.contract.diagnostics import status_name
from flexarm_ros.contract.markers import FRAME_ID
from flexarm_ros.contract.topics import full_topic, NAMESPACE, TOPICS, Topics

#: No numba kernel runs here, in this process or in the processes it starts: the
#: module does not wait for the session's warm-up (conftest.py).
pytestmark = pytest.mark.no_kernels

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
LAYOUT = os.path.join(REPO, 'config', 'foxglove', 'flexarm_layout.json')
GRAPH = {full_topic(name, NAMESPACE) for name in TOPICS}


@pytest.fixture(scope='module')
def layout():
    with open(LAYOUT, encoding='utf-8') as stream:
        return json.load(stream)


def _panels(tree):
    if isinstance(tree, str):
        return [tree]
    return _panels(tree['first']) + _panels(tree['second'])


def _scripts(layout):
    """Return ``(inputs, output, source)`` of each user script."""
    out = []
    for script in layout['userNodes'].values():
        source = script['sourceCode']
        inputs = re.search(r'export const inputs = \[(.*?)\];', source, re.S).group(1)
        output = re.search(r'export const output = "(.*?)";', source).group(1)
        out.append((re.findall(r'"(.*?)"', inputs), output, source))
    return out


def test_the_panels_of_the_tree_are_configured(layout):
    assert set(layout) >= {'configById', 'layout', 'globalVariables', 'userNodes'}
    panels = _panels(layout['layout'])
    assert sorted(panels) == sorted(layout['configById'])
    kinds = sorted(p.split('!')[0] for p in panels)
    assert kinds == ['3D', 'Plot', 'Plot', 'Plot', 'Plot']


def test_the_layout_names_only_topics_of_the_graph(layout):
    scripts = _scripts(layout)
    outputs = {output for _, output, _ in scripts}
    assert all(o.startswith('/studio_script/') for o in outputs)
    used = set()
    for panel, config in layout['configById'].items():
        if panel.startswith('3D!'):
            used |= set(config['topics'])
            assert config['followTf'] == FRAME_ID
        else:
            for path in config['paths']:
                used.add(re.match(r'^(/[^.]+)\.', path['value']).group(1))
    for inputs, _, _ in scripts:
        used |= set(inputs)
    assert used - outputs <= GRAPH, (used - outputs) - GRAPH
    assert full_topic(Topics.MARKERS, NAMESPACE) in used
    # the plots use the fields the topics have
    fields = {re.sub(r'\[\d+\]$', '', p['value'].split('.', 1)[1])
              for c in layout['configById'].values() for p in c.get('paths', ())
              if not p['value'].startswith('/studio_script/')}
    assert fields <= {'position', 'velocity', 'effort', 'data'}


def test_the_threshold_script_reads_the_monitor_status(layout):
    ((inputs, output, source),) = _scripts(layout)
    assert f'"{status_name(NAMESPACE, "monitor")}"' in source
    assert 'key === "threshold"' in source
    plotted = [p['value'] for p in layout['configById']['Plot!epsilon']['paths']]
    assert plotted == [f'{output}.epsilon', f'{output}.threshold']
    assert full_topic(Topics.MONITOR_STAMPED, NAMESPACE) in inputs

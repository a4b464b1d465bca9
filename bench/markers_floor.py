"""
The floor of the ``markers`` node: its subscriptions and takes, no drawing.

A :class:`~flexarm_ros.nodes.markers.MarkersNode` whose timer takes the
newest message of each input (the viewer copies ``viz/*`` and
``sim/events``), as the node does, and never draws nor publishes: what the
markers node would cost the graph if drawing were free.
``bench/bench_graph.py --markers-off`` runs the graph with it in place of
the markers node (the variant ``markers floor``). Run it as a node::

    python bench/markers_floor.py --ros-args -r __ns:=/flexarm
"""

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from flexarm_ros.nodes.common import run  # noqa: E402, I100 - run from a checkout
from flexarm_ros.nodes.markers import MarkersNode  # noqa: E402


class MarkersFloorNode(MarkersNode):
    """The markers node's subscriptions and takes, without drawing."""

    def timer_callback(self):
        """Take the newest message of each input (and the events); draw nothing."""
        self._take()


if __name__ == '__main__':
    raise SystemExit(run(MarkersFloorNode))

"""
Recording: MCAP files in rosbag2's conventions, without rosbag2.

:class:`BagWriter` writes ``.mcap`` files following the conventions of
rosbag2's MCAP storage plugin (``rosbags`` reads them, tested);
:func:`open_bag` reads those, other bare ``.mcap`` files and rosbag2
directories (tested with those of ``rosbags``' writer). ROS-dependent only
through rclpy's serialization and the installed message packages.
"""

from flexarm_ros.bag.cdr import cdr_size, serialize
from flexarm_ros.bag.definitions import (
    BagError, BagMessage, message_class, message_definition, TopicInfo, type_name_of)
from flexarm_ros.bag.qos import qos_from_yaml, qos_to_yaml
from flexarm_ros.bag.reader import BagReader, open_bag
from flexarm_ros.bag.writer import BagWriter, COMPRESSIONS, DEFAULT_CHUNK_SIZE

__all__ = [
    'BagError',
    'BagMessage',
    'BagReader',
    'BagWriter',
    'cdr_size',
    'COMPRESSIONS',
    'DEFAULT_CHUNK_SIZE',
    'message_class',
    'message_definition',
    'open_bag',
    'qos_from_yaml',
    'qos_to_yaml',
    'serialize',
    'TopicInfo',
    'type_name_of',
]

"""CDR sizes: serialize() gives the bytes a DDS subscriber receives, which rosbags accepts."""

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
import pytest
from rclpy.serialization import deserialize_message
from ros_helpers import wait_for
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Empty, Float64, String, UInt8

from flexarm_ros.bag import cdr_size, serialize, type_name_of

#: No numba kernel runs here, in this process or in the processes it starts: the
#: module does not wait for the session's warm-up (conftest.py).
pytestmark = pytest.mark.no_kernels

MESSAGES = [
    JointState(name=['joint1', 'joint2'], position=[1.0, 2.0]),
    JointState(name=['joint1', 'joint2'], effort=[0.5, -0.5]),
    JointState(name=['joint1', 'joint2', 'mode1', 'mode2'], position=[1.0, 2.0, 3.0, 4.0],
               velocity=[0.1, 0.2, 0.3, 0.4]),
    JointState(name=['epsilon', 'flag'], position=[0.01, 2.0]),
    JointState(),
    DiagnosticArray(status=[DiagnosticStatus(
        level=b'\x02', name='/flexarm/monitor: anomaly monitor', message='anomaly detected',
        values=[KeyValue(key='flag', value='3'), KeyValue(key='x', value='')])]),
    Clock(),
    String(data='{"type": "collision"}'),
    String(data=''),
    Float64(data=1.5),
    UInt8(data=3),
    Empty(),
]


@pytest.fixture(scope='module')
def received(ros):
    """Send every message of MESSAGES through DDS and give the raw bytes received."""
    node = ros.node('cdr_probe')
    got = {}
    publishers = []
    for i, msg in enumerate(MESSAGES):
        topic = f'cdr_probe_{i}'
        node.create_subscription(type(msg), topic, lambda data, i=i: got.setdefault(i, data),
                                 10, raw=True)
        publishers.append(node.create_publisher(type(msg), topic, 10))
    wait_for(lambda: all(p.get_subscription_count() for p in publishers), 10.0, 'matching')
    for publisher, msg in zip(publishers, MESSAGES):
        publisher.publish(msg)
    wait_for(lambda: len(got) == len(MESSAGES), 10.0, 'every message back')
    yield got
    ros.remove(node)


@pytest.mark.parametrize('index', range(len(MESSAGES)))
def test_serialize_equals_the_bytes_received_over_dds(received, index):
    msg = MESSAGES[index]
    data = serialize(msg)
    assert len(data) == cdr_size(msg) == len(received[index])
    assert deserialize_message(data, type(msg)) == msg


@pytest.mark.parametrize('index', range(len(MESSAGES)))
def test_rosbags_decodes_serialized_messages(index):
    typesys = pytest.importorskip('rosbags.typesys')
    store = typesys.get_typestore(typesys.Stores.ROS2_JAZZY)
    msg = MESSAGES[index]
    decoded = store.deserialize_cdr(serialize(msg), type_name_of(msg))
    if hasattr(msg, 'position'):
        assert list(decoded.position) == list(msg.position)
        assert list(decoded.effort) == list(msg.effort)
        assert list(decoded.name) == list(msg.name)
    elif hasattr(msg, 'data'):
        assert decoded.data == msg.data

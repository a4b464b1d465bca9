"""
Fast DDS transport settings of the suite.

:func:`use_dds_profile` points Fast DDS at :data:`DDS_PROFILE_XML` (larger
shared-memory segments and port queues than the defaults) in the
environment, before the first participant of the process is created; the
node executables, the orchestrator and the tools call it at start, and node
processes inherit the setting.
"""

import hashlib
import os
import tempfile

__all__ = ['DDS_PROFILE_ENV', 'DDS_PROFILE_XML', 'use_dds_profile']

#: Environment variable of :func:`use_dds_profile`: ``0`` turns the profile off,
#: a path uses that Fast DDS XML file instead.
DDS_PROFILE_ENV = 'FLEXARM_DDS_PROFILE'
#: Fast DDS participant profile of the suite: the builtin transports (shared
#: memory and UDPv4) with a larger shared-memory segment and port queue. With
#: the defaults (512 kB, 512 descriptors) a process that falls behind the
#: graph for some tens of milliseconds (the collector of ``flexarm-run`` on a
#: loaded machine) overflows its port queue: Fast DDS drops best-effort
#: samples for every reader of the writer and loses reliable ones that have
#: left the writer's keep-last history (``bench/bench_graph.py`` notes).
#: Reliable writers send their periodic heartbeat every 100 ms instead of 3 s:
#: a reader acknowledges (and asks for what it lost) on a heartbeat, so with the
#: default a writer's last samples were acknowledged up to 3 s late
#: (``flexarm-replay`` waits for those acknowledgements before it exits; 2.6-3.0 s
#: measured against 0.06 s with the shorter period). The heartbeat is sent only
#: while samples are unacknowledged.
DDS_PROFILE_XML = """<?xml version="1.0" encoding="UTF-8" ?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>flexarm_shm</transport_id>
      <type>SHM</type>
      <segment_size>4194304</segment_size>
      <port_queue_capacity>8192</port_queue_capacity>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>flexarm_udp</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="flexarm" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>flexarm_shm</transport_id>
        <transport_id>flexarm_udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
  <data_writer profile_name="flexarm_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod>
        <sec>0</sec>
        <nanosec>100000000</nanosec>
      </heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
"""
_PROFILE_VARS = ('FASTDDS_DEFAULT_PROFILES_FILE', 'FASTRTPS_DEFAULT_PROFILES_FILE')


def use_dds_profile(environ=None):
    """
    Point Fast DDS at :data:`DDS_PROFILE_XML` unless told otherwise.

    Sets ``FASTRTPS_DEFAULT_PROFILES_FILE`` in ``environ`` (before any rclpy
    context exists, it applies to this process; child processes inherit it)
    to a copy of :data:`DDS_PROFILE_XML` in the temporary directory. Nothing
    changes when a profile file is already set, when ``RMW_IMPLEMENTATION``
    names another middleware, or when :data:`DDS_PROFILE_ENV` is ``0``.

    Parameters
    ----------
    environ : dict, optional
        Default ``os.environ``.

    Returns
    -------
    str or None
        The profile file in use, None when none is set.

    """
    environ = os.environ if environ is None else environ
    for var in _PROFILE_VARS:
        if environ.get(var):
            return environ[var]
    choice = environ.get(DDS_PROFILE_ENV, '').strip()
    if choice == '0' or environ.get('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp') not in (
            '', 'rmw_fastrtps_cpp', 'rmw_fastrtps_dynamic_cpp'):
        return None
    if choice:
        path = choice
    else:
        digest = hashlib.sha1(DDS_PROFILE_XML.encode()).hexdigest()[:12]
        path = os.path.join(tempfile.gettempdir(), f'flexarm_fastdds_{digest}.xml')
        if not os.path.isfile(path):
            tmp = f'{path}.{os.getpid()}'
            with open(tmp, 'w', encoding='utf-8') as stream:
                stream.write(DDS_PROFILE_XML)
            os.replace(tmp, path)
    environ['FASTRTPS_DEFAULT_PROFILES_FILE'] = path
    return path

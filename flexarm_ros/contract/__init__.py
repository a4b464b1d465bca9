"""
The graph contract: what every part of the suite agrees on about the ROS graph.

Topic names, types, QoS and layouts (:mod:`.topics`), stamps
(:mod:`.stamps`), CDR encode and decode of the per-sample messages
(:mod:`.codec`), rclpy message builders (:mod:`.messages`), the
``/diagnostics`` statuses (:mod:`.diagnostics`) and the Fast DDS transport
settings (:mod:`.dds`). It sits below the nodes, the recorder, the bag tools,
replay and the orchestrator and imports none of them.
"""

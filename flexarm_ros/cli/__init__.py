"""
Command-line tools of flexarm_ros that need no ROS.

``flexarm-sim`` (:mod:`flexarm_ros.cli.sim`) runs a scenario offline and
writes its summary, series and figures.
"""

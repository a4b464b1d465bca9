"""
Detector campaigns: many offline runs drawn from a spec, on Dask, and their report.

:mod:`~flexarm_ros.campaign.spec` validates a campaign spec and expands it
into plain scenarios; :mod:`~flexarm_ros.campaign.runs` runs one (ROS-free);
:mod:`~flexarm_ros.campaign.engine` runs them all on Dask distributed,
resumably, into Parquet tables; :mod:`~flexarm_ros.campaign.report` draws the
ROC and delay figures and writes the markdown report.
"""

<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>flexarm_ros</name>
  <version>0.1.0</version>
  <description>
    Emulator of a flexible two-link robot arm for ROS 2 Jazzy: a ROS-free numeric
    core (model, PD controller, observer, monitor) and thin rclpy nodes around it.
  </description>
  <maintainer email="team@flexarm.example">flexarm team</maintainer>
  <license>Apache-2.0</license>

  <!-- Every package imported by flexarm_ros, as setup.py declares it
       (test/test_dependencies.py checks both against the imports). -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-pil</exec_depend>
  <!-- mcap, lz4 and zstandard come from pip: ros/rosdistro's rosdep/python.yaml
       (checked at 8468e88, 2026-08) has no key for them; the names follow its
       convention for pip packages, python3-<name>-pip (python3-rosbags-pip
       below is one), and resolve once such keys are added there or in a local
       rosdep source. -->
  <exec_depend>python3-mcap-pip</exec_depend>
  <exec_depend>python3-lz4-pip</exec_depend>
  <exec_depend>python3-zstandard-pip</exec_depend>
  <!-- detector campaigns (flexarm-campaign): scipy for the report's intervals;
       python3-scipy and python3-pydantic are rosdep keys; distributed, dask and
       pyarrow follow the same python3-<name>-pip convention as above (not checked
       against rosdep/python.yaml this time). -->
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-pydantic</exec_depend>
  <exec_depend>python3-distributed-pip</exec_depend>
  <exec_depend>python3-dask-pip</exec_depend>
  <exec_depend>python3-pyarrow-pip</exec_depend>

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-pytest-xdist</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <test_depend>python3-rosbags-pip</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

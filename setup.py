"""Packaging of flexarm_ros for colcon (ament_python) and for pip."""

from glob import glob
import os

from setuptools import find_packages
from setuptools import setup

package_name = 'flexarm_ros'

# The ROS 2 Jazzy wheels from PyPI make a plain virtual environment work
# without a ROS installation. In a real ROS workspace (colcon build over a
# sourced /opt/ros/jazzy) rclpy and the messages come from ROS itself, and the
# pip names are unwanted: set FLEXARM_NO_ROS_WHEELS=1 there to drop them from
# install_requires. They stay available as the extra `ros` either way.
ROS_WHEELS = [
    'ros-jazzy-rclpy',
    'ros-jazzy-common-interfaces',
    'ros-jazzy-rmw-fastrtps-cpp',
]

# Each is imported by flexarm_ros (test/test_dependencies.py checks that, and
# that package.xml declares the same); lz4 and zstandard read compressed MCAP
# chunks (flexarm_ros.bag.reader).
install_requires = [
    'numpy>=1.26,<3',
    'numba>=0.59,<1',
    'PyYAML>=6,<7',
    'matplotlib>=3.7,<4',
    'mcap>=1.1,<2',
    'lz4>=4,<5',
    'zstandard>=0.20,<1',
    # detector campaigns (flexarm-campaign): the spec's validation, the cluster, the
    # tables, the report's confidence intervals
    'pydantic>=2.6,<3',
    'distributed>=2024.8',  # Dask distributed
    'dask>=2024.8',  # its configuration (how the local cluster starts workers)
    'pyarrow>=15',
    'scipy>=1.11,<2',
    # the animations' frames (flexarm-plot --animate)
    'pillow>=9',
]
if os.environ.get('FLEXARM_NO_ROS_WHEELS') != '1':
    install_requires += ROS_WHEELS

extras_require = {
    'ros': ROS_WHEELS,
    'test': [
        'pytest>=7',
        # the suite on three worker processes (pytest -n 3 --dist loadfile); 3.8 lets
        # test/conftest.py keep its order of the modules (loadscope_reorder)
        'pytest-xdist>=3.8,<4',
        # the plugin set of ament_flake8 (Jazzy)
        'flake8>=6',
        'flake8-builtins',
        'flake8-comprehensions',
        'flake8-docstrings',
        'flake8-import-order',
        'flake8-quotes',
        'pydocstyle>=6',
        # for the colcon build test
        'colcon-core',
        'colcon-ros',
        'rosbags>=0.10,<1',
        # property-based tests of the scenario loader
        'hypothesis>=6,<7',
    ],
    # MP4 animations (flexarm-plot --animate run.mp4): ffmpeg from a Python package
    'video': ['imageio-ffmpeg>=0.4,<1'],
}

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', sorted(glob('config/*.yaml'))),
        ('share/' + package_name + '/config/scenarios',
         sorted(glob('config/scenarios/*.yaml'))),
        ('share/' + package_name + '/config/campaigns',
         sorted(glob('config/campaigns/*.yaml'))),
        ('share/' + package_name + '/config/foxglove', sorted(glob('config/foxglove/*.json'))),
    ],
    python_requires='>=3.10',
    install_requires=install_requires,
    extras_require=extras_require,
    zip_safe=True,
    maintainer='flexarm team',
    maintainer_email='team@flexarm.example',
    description='Emulator of a flexible two-link robot arm for ROS 2 Jazzy.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'flexarm-sim = flexarm_ros.cli.sim:main',
            'flexarm-run = flexarm_ros.cli.run:main',
            'flexarm-replay = flexarm_ros.cli.replay:main',
            'flexarm-analyze = flexarm_ros.cli.analyze:main',
            'flexarm-plot = flexarm_ros.cli.plot:main',
            'flexarm-campaign = flexarm_ros.cli.campaign:main',
            'plant = flexarm_ros.nodes.entry:plant',
            'observer = flexarm_ros.nodes.entry:observer',
            'controller = flexarm_ros.nodes.entry:controller',
            'monitor = flexarm_ros.nodes.entry:monitor',
            'injector = flexarm_ros.nodes.entry:injector',
            'recorder = flexarm_ros.nodes.entry:recorder',
            'markers = flexarm_ros.nodes.entry:markers',
        ],
    },
)

"""One arm's graph for a ROS 2 apt install (drivers, fusion, admittance, PD bridge).

    ros2 launch exo_bringup arm.launch.py params:=/path/to/config_b.yaml namespace:=right

A second arm is one more include with ``namespace:=left`` (and its own
buses and sensor addresses in its parameter file).
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description() -> LaunchDescription:
    default = os.path.join(get_package_share_directory('exo_bringup'), 'config', 'config_a.yaml')
    params = LaunchConfiguration('params')
    namespace = LaunchConfiguration('namespace')
    nodes = [Node(package='exo_drivers', executable='ft_sensor_node', name=f'ft_{s}',
                  namespace=namespace, parameters=[params, {'sensor': s}])
             for s in ('upper', 'lower', 'wrist')]
    nodes += [
        Node(package='exo_drivers', executable='joint_can_node', name='joint_can',
             namespace=namespace, parameters=[params]),
        Node(package='exo_fusion', executable='fusion_node', name='fusion',
             namespace=namespace, parameters=[params]),
        Node(package='exo_admittance', executable='admittance_node', name='admittance',
             namespace=namespace, parameters=[params]),
        Node(package='exo_admittance', executable='pd_bridge_node', name='pd_bridge',
             namespace=namespace, parameters=[params]),
    ]
    return LaunchDescription([
        DeclareLaunchArgument('params', default_value=default,
                              description='ROS 2 parameter file of the arm'),
        DeclareLaunchArgument('namespace', default_value='right', description='arm namespace'),
        *nodes,
    ])

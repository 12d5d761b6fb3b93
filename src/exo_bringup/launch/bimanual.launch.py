"""Two arms, ``/right`` and ``/left``: ``arm.launch.py`` twice, each with its own parameter file.

    ros2 launch exo_bringup bimanual.launch.py right_params:=right.yaml left_params:=left.yaml
    ros2 launch exo_bringup bimanual.launch.py emulate:=true

Each arm's file holds its own buses and sensor addresses; with ``emulate``
each arm gets its own twin, on its namespace's ports (right 27100, left
27200). ``composed`` is passed to both.
"""

from __future__ import annotations

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, GroupAction, IncludeLaunchDescription
from launch.launch_description_sources import PythonLaunchDescriptionSource
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution, ThisLaunchFileDir

ARMS = ('right', 'left')


def generate_launch_description() -> LaunchDescription:
    arm = PathJoinSubstitution([ThisLaunchFileDir(), 'arm.launch.py'])
    arguments = [
        *(DeclareLaunchArgument(f'{side}_params', default_value='',
                                description=f'parameter file of the {side} arm '
                                            '(default: the installed config_a.yaml)')
          for side in ARMS),
        DeclareLaunchArgument('emulate', default_value='false',
                              description='start each arm\'s emulated robot and run against it'),
        DeclareLaunchArgument('composed', default_value='false',
                              description='one composed_arm process per arm'),
    ]
    # A scoped group per arm: one arm's launch configurations never leak into the other's.
    arms = [GroupAction(scoped=True, actions=[IncludeLaunchDescription(
        PythonLaunchDescriptionSource(arm),
        launch_arguments={'params': LaunchConfiguration(f'{side}_params'),
                          'namespace': side,
                          'port_base': '',  # each arm its namespace's ports
                          'emulate': LaunchConfiguration('emulate'),
                          'composed': LaunchConfiguration('composed')}.items())])
        for side in ARMS]
    return LaunchDescription([*arguments, *arms])

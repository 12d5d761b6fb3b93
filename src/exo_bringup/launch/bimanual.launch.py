"""Two arms, ``/right`` and ``/left``: ``arm.launch.py`` twice, each with its own parameter file,
or every arm of a robot file.

    ros2 launch exo_bringup bimanual.launch.py right_params:=right.yaml left_params:=left.yaml
    ros2 launch exo_bringup bimanual.launch.py emulate:=true
    ros2 launch exo_bringup bimanual.launch.py robot:=/path/to/robot_bimanual.yaml emulate:=true
    ros2 launch exo_bringup bimanual.launch.py robot:=/path/to/robot_bimanual.yaml twin:=true

Each arm's file holds its own buses and sensor addresses; with ``emulate``
each arm gets its own twin, on its namespace's ports (right 27100, left
27200). ``composed`` is passed to both.

``robot``: a robot file (:mod:`exo_bringup.robot`, e.g. the installed
``config/robot_bimanual.yaml``) instead of ``right_params``/``left_params``:
its arms, each on its namespace, parameter file and port base; with
``emulate`` one twin process for all of them (``exo twin --robot``), the
nodes started once it is ready; with ``twin`` against a robot twin already
running (``exo twin --robot FILE``, or with the simulated person in both arms
``exo twin --robot FILE --operator carry``). What starts is
:func:`exo_bringup.launch_plan.robot_plan`.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

from launch import LaunchContext, LaunchDescription
from launch.actions import (DeclareLaunchArgument, EmitEvent, ExecuteProcess, GroupAction,
                            IncludeLaunchDescription, OpaqueFunction, RegisterEventHandler)
from launch.event_handlers import OnProcessExit, OnProcessIO
from launch.events import Shutdown
from launch.launch_description_sources import PythonLaunchDescriptionSource
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution, ThisLaunchFileDir

from exo_bringup.launch_plan import check_bimanual_arguments, parse_bool, robot_plan

ARMS = ('right', 'left')


def _arm_launch():
    """arm.launch.py as a module (installed next to this file): its node actions."""
    spec = importlib.util.spec_from_file_location(
        'exo_arm_launch', Path(__file__).resolve().with_name('arm.launch.py'))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def bimanual_actions(context: LaunchContext) -> list:
    """The two includes of arm.launch.py, or with ``robot`` the robot plan's actions."""
    def arg(name: str) -> str:
        return LaunchConfiguration(name).perform(context)

    robot = arg('robot')
    check_bimanual_arguments(robot, arg('right_params'), arg('left_params'),
                             parse_bool(arg('twin'), 'twin'))
    if not robot.strip():
        arm = PathJoinSubstitution([ThisLaunchFileDir(), 'arm.launch.py'])
        # A scoped group per arm: one arm's launch configurations never leak into the other's.
        return [GroupAction(scoped=True, actions=[IncludeLaunchDescription(
            PythonLaunchDescriptionSource(arm),
            launch_arguments={'params': LaunchConfiguration(f'{side}_params'),
                              'namespace': side,
                              'side': side,  # the arm's own URDF, whatever the file says
                              'port_base': '',  # each arm its namespace's ports
                              'emulate': LaunchConfiguration('emulate'),
                              'composed': LaunchConfiguration('composed')}.items())])
            for side in ARMS]
    plan = robot_plan(robot, emulate=parse_bool(arg('emulate'), 'emulate'),
                      composed=parse_bool(arg('composed'), 'composed'),
                      twin=parse_bool(arg('twin'), 'twin'))
    arm_launch = _arm_launch()
    nodes = [node for arm in plan.arms for node in arm_launch.plan_nodes(arm)]
    if plan.twin is None:
        return nodes
    twin = ExecuteProcess(cmd=list(plan.twin), name='exo_twin_robot', output='screen')
    return [
        # Every arm's ports are bound before the first ready line: then all the nodes start.
        RegisterEventHandler(OnProcessIO(target_action=twin,
                                         on_stdout=arm_launch._when_ready(nodes))),
        RegisterEventHandler(OnProcessExit(target_action=twin, on_exit=[EmitEvent(
            event=Shutdown(reason='the robot\'s twin ended'))])),
        twin,
    ]


def generate_launch_description() -> LaunchDescription:
    arguments = [
        *(DeclareLaunchArgument(f'{side}_params', default_value='',
                                description=f'parameter file of the {side} arm '
                                            '(default: the installed config_a.yaml)')
          for side in ARMS),
        DeclareLaunchArgument('robot', default_value='',
                              description='a robot file (its arms, parameter files and port '
                                          'bases) instead of right_params/left_params'),
        DeclareLaunchArgument('emulate', default_value='false',
                              description='start each arm\'s emulated robot and run against it'),
        DeclareLaunchArgument('composed', default_value='true',
                              description='one composed_arm process per arm (true) or a '
                                          'process per node'),
        DeclareLaunchArgument('twin', default_value='false',
                              description='with robot: run against a robot twin already '
                                          'running (exo twin --robot FILE [--operator carry])'),
    ]
    return LaunchDescription([*arguments, OpaqueFunction(function=bimanual_actions)])

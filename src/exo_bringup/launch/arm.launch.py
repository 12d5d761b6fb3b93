"""One arm's graph: the F/T nodes of the file's sensors, joint_can, fusion, admittance, PD bridge.

    ros2 launch exo_bringup arm.launch.py params:=/path/to/config_b.yaml namespace:=right
    ros2 launch exo_bringup arm.launch.py params:=config_b.yaml emulate:=true
    ros2 launch exo_bringup arm.launch.py composed:=false   # a process per node

Arguments:

* ``params``: the ROS 2 parameter file of the arm (default: the installed
  ``config_a.yaml``). Its ``sensors`` decide which ``ft_<sensor>`` nodes start.
* ``namespace``: the arm (default ``right``).
* ``emulate``: also start the emulated robot (``exo twin``: Net F/T boxes
  and CiA 402 drives on 127.0.0.1) and point the drivers at it; the nodes
  start once it is ready, and the launch ends if it ends.
* ``port_base``: the twin's first port (default: the namespace's own).
* ``composed``: the one ``composed_arm`` process (the control path run per
  SYNC; the default) or, ``false``, a process per node. The default is the design
  that held in measurement (docs/bringup.md, "Launch files"): with a process per
  node on 2 cores, an F/T process was held up for 333-349 ms at times, past the
  fusion's sensor timeout: a sensor lost for 0.5-0.9 s in 3 of 20 starts, the safe
  state latched (wrist lost) in 1 of 12 and 1 of 17 more, fused torques at 28-257
  Hz; composed, the cycle reads the sensors just before the fusion: fused torques
  in 20 of 20 starts, at 269-812 Hz.

What starts is :func:`exo_bringup.launch_plan.arm_plan` of these; a second
arm is one more include with its own namespace and parameter file
(``bimanual.launch.py``).
"""

from __future__ import annotations

import tempfile

from launch import LaunchContext, LaunchDescription
from launch.actions import (DeclareLaunchArgument, EmitEvent, ExecuteProcess, OpaqueFunction,
                            RegisterEventHandler)
from launch.event_handlers import OnProcessExit, OnProcessIO
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from exo_bringup.launch_plan import (ArmPlan, NodeSpec, arm_plan, default_params, parse_bool,
                                     parse_port_base)


def _node(plan: ArmPlan, spec: NodeSpec, overrides_file: str | None) -> Node:
    parameters: list = [plan.params]
    if spec.name is None:  # composed_arm: its nodes' overrides keyed by their names
        if overrides_file is not None:
            parameters.append(overrides_file)
    elif spec.parameters:
        parameters.append(dict(spec.parameters))
    return Node(package=spec.package, executable=spec.executable, name=spec.name,
                namespace=plan.namespace, parameters=parameters, output='screen')


def _when_ready(actions: list):
    """An on_stdout handler that hands out ``actions`` once, at the twin's ready line."""
    seen = bytearray()
    done = False

    def on_stdout(event):
        nonlocal done
        if done:
            return None
        seen.extend(event.text)
        if b' ready ' not in seen:
            return None
        done = True
        return actions

    return on_stdout


def plan_nodes(plan: ArmPlan) -> list[Node]:
    """The Node actions of a plan (``bimanual.launch.py`` uses it too)."""
    overrides_file = None
    if plan.composed and plan.overrides_document():
        with tempfile.NamedTemporaryFile('w', prefix='exo_arm_', suffix='.yaml',
                                         delete=False) as f:
            overrides_file = f.name
        plan.write_overrides(overrides_file)
    return [_node(plan, spec, overrides_file) for spec in plan.nodes]


def arm_actions(context: LaunchContext) -> list:
    """The actions of :func:`arm_plan` for this launch's arguments."""
    def arg(name: str) -> str:
        return LaunchConfiguration(name).perform(context)

    plan = arm_plan(arg('params') or default_params(), arg('namespace'),
                    emulate=parse_bool(arg('emulate'), 'emulate'),
                    composed=parse_bool(arg('composed'), 'composed'),
                    port_base=parse_port_base(arg('port_base')),
                    side=arg('side').strip() or None)
    nodes = plan_nodes(plan)
    if plan.twin is None:
        return nodes
    twin = ExecuteProcess(cmd=list(plan.twin), name=f'exo_twin_{plan.namespace}',
                          output='screen')
    return [
        # The drivers open their devices at start-up: start them once the twin listens.
        RegisterEventHandler(OnProcessIO(target_action=twin, on_stdout=_when_ready(nodes))),
        RegisterEventHandler(OnProcessExit(target_action=twin, on_exit=[EmitEvent(
            event=Shutdown(reason=f'the twin of /{plan.namespace} ended'))])),
        twin,
    ]


def generate_launch_description() -> LaunchDescription:
    return LaunchDescription([
        DeclareLaunchArgument('params', default_value='',
                              description='ROS 2 parameter file of the arm '
                                          '(default: the installed config_a.yaml)'),
        DeclareLaunchArgument('namespace', default_value='right', description='arm namespace'),
        DeclareLaunchArgument('side', default_value='',
                              description="the arm's URDF for the fusion, right or left "
                                          "(default: the namespace's when it is right or "
                                          "left, else the parameter file's side)"),
        DeclareLaunchArgument('emulate', default_value='false',
                              description='start the emulated robot (exo twin) and run '
                                          'against it'),
        DeclareLaunchArgument('port_base', default_value='',
                              description="the twin's first port (default: the namespace's)"),
        DeclareLaunchArgument('composed', default_value='true',
                              description='one composed_arm process (true) or one per node'),
        OpaqueFunction(function=arm_actions),
    ])

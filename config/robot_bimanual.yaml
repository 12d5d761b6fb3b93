# EXO-UL8, both arms: the robot file of `exo twin --robot`,
# `exo bringup --robot` and `ros2 launch exo_bringup bimanual.launch.py robot:=`.
# A plain YAML file, not a ROS 2 parameter file (src/exo_bringup/exo_bringup/robot.py).
#
# Per arm:
#   namespace  the arm's nodes' namespace (/right/fusion ...)
#   params     its ROS 2 parameter file, relative to this file's directory: the
#              sensor set and filter, and on the robot its CAN buses and F/T
#              sensor addresses (joint_can, ft_<sensor>)
#   side       optional: right or left, the URDF the arm's fusion loads (over the
#              file's side parameter; default: the namespace, when it is right or left)
#   port_base  optional: the twin's first UDP port on 127.0.0.1 (F/T boxes on
#              base+0..2, CAN buses on base+10..12); default the namespace's
#              (right 27100, left 27200). Two arms' ports must not overlap.
#
# Both arms here share config_a.yaml, so both have the nodes' default CAN buses
# (can0-can2) and F/T boxes: right for the twin (--emulate, --twin), which gives
# each arm its own ports. On the robot itself give each arm a parameter file of
# its own with its joint_can buses and ft_<sensor> addresses: arms that would
# share a bus or a box are refused (two masters would drive one arm twice).
arms:
  - namespace: right
    params: config_a.yaml
  - namespace: left
    params: config_a.yaml

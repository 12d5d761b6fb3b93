# Configuration B: lower and wrist sensors (the upper cuff detached).
# The noise values are the full set's baseline R; the reduced set's
# compensated R̃ (eq. 24) is derived from them, never typed by hand.
# With compensate: false, `uncompensated` says what runs: zero_reading
# (the default: the full set's filter, the missing sensor's rows reading
# zero, the paper's 'uncompensated' case per Fig. 7's caption) or
# rows_removed (the full-set R without its rows). See config_a.yaml for
# the reasoning behind every value.
/**:
  ros__parameters:
    sensors: [lower, wrist]
    compensate: true
    uncompensated: zero_reading
    filter: time_varying
    compensation:
      takeover: proximal
    sample_period: 0.001
    process_noise: [40.0, 40.0, 40.0, 15.0, 15.0, 1.6, 1.6]
    noise:
      upper: [4.892e-3, 4.892e-3, 4.892e-3]
      lower: [9.766e-3, 9.766e-3, 9.766e-3, 1.5e-3, 1.5e-3]
      wrist: [1.073e-2, 1.073e-2, 1.073e-2, 2.25e-3, 2.25e-3, 1.0e-4, 1.0e-4]
    noise_model: constant
    wrench_noise:
      upper: [4.0e-4, 4.0e-4, 1.6e-3, 2.5e-7, 2.5e-7, 2.5e-7]
      lower: [4.0e-4, 4.0e-4, 1.6e-3, 2.5e-7, 2.5e-7, 2.5e-7]
      wrist: [4.0e-4, 4.0e-4, 1.6e-3, 2.5e-7, 2.5e-7, 2.5e-7]
    noise_floor: 1.0e-4
    time_constant: [0.1, 0.1, 0.1, 0.08, 0.06, 0.05, 0.05]
    gain: [0.5, 0.5, 0.6, 0.6, 1.5, 2.0, 2.0]
    rest_posture: [0.279, 0.595, 0.073, 1.172, -0.01, -0.035, 0.103]
# The F/T nodes, one per box, keyed by node name (after /** so that they
# win): `ros2 run exo_drivers ft_sensor_node --ros-args -r __node:=ft_upper
# --params-file <this file>` serves the upper sensor. On a robot each box's
# address (and port, default 49152) goes here too; `sensors` above decides
# which of them a launch starts.
/**/ft_upper:
  ros__parameters:
    sensor: upper
/**/ft_lower:
  ros__parameters:
    sensor: lower
/**/ft_wrist:
  ros__parameters:
    sensor: wrist

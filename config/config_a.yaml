# Configuration A: all three sensors (upper, lower, wrist) -- the baseline.
# ROS 2 parameter file, loaded unchanged by the fusion and admittance nodes
# and by `exo tune`. Names and bounds: src/exo_fusion/exo_fusion/params.py.
#
# Why these values
# ----------------
# noise.*: diag R of the full set [N²·m²]. Each variance says how well a
#   sensor's joint torque stands for the operator's effort on that joint; it
#   covers sensor noise (Mini40: ~0.02 N, ~0.5 mN·m at rest) and, much larger,
#   cuff and soft-tissue dynamics and misalignment, so it is tuned, not
#   measured. Per joint the combined standard deviation is 0.05 N·m
#   (shoulder, J1-3), 0.03 N·m (J4-5) and 0.01 N·m (wrist, J6-7), split
#   between the sensors by trust: on J1-3 the shares 0.511 / 0.256 / 0.233
#   (upper / lower / wrist) reproduce the paper's eqs. 25-26 (the lower
#   sensor's share of joint 1 is 0.256 in A and 0.767 once compensated in B);
#   on J4-5 the nearer lower sensor gets 0.6, the wrist 0.4.
# process_noise: diag Q_Γ [N²·m²/s²] of the random walk (eq. 4), the expected
#   rate of change of the operator's joint torques (σ ≈ 6.3, 3.9, 1.3 N·m/s).
#   With R above, the steady-state gains of a joint sum to about 0.12 per
#   1 ms step: a fusion time constant of about 8 ms (a 19 Hz corner), above
#   the < 10 Hz band of voluntary arm forces and well below the admittance
#   time constants.
# noise_model: constant runs the noise.* variances above (the paper's R);
#   wrench builds R(θ) = J_sᵀ Σ_s J_s + noise_floor per sensor every cycle
#   (docs/method.md). wrench_noise.*: Σ_s, the Mini40's noise at rest, 2
#   resolutions as the s.d. (0.02, 0.02, 0.04 N; 0.5 mN·m; measured 1.2-2.2,
#   docs/reference/mini40.md). noise_floor: model error per joint torque,
#   1e-4 N²·m² (10 mN·m), the smallest variance noise.* assigns (wrist,
#   J6-7): the cuffs' and tissue's error does not vanish because the sensor
#   is quiet. It keeps the wrist's R positive definite (7 torques from a
#   6-axis wrench). With the sensor noise alone (1e-6) the simulated loop
#   oscillated at the wrist (docs/method.md).
# time_constant, gain: eq. 15 makes each joint a spring 1/a [N·m/rad] with a
#   damper τ/a [N·m·s/rad] (in Γ̂, the fused torque) about rest_posture. a is
#   chosen so that holding a joint 90° away costs Γ̂ of about 25 % of Table
#   I's limit (J1: 1.57 rad / 0.5 = 3.1 N·m, 20 % of 15.6 N·m); τ of 50-100 ms
#   gives damping of 0.03-0.2 N·m·s/rad, which feels responsive yet filters
#   the last of the sensor noise. Exact discretisation (eq. 16) is stable for
#   any τ > 0 at 1 kHz.
# rest_posture: where that spring is anchored, which the paper leaves open
#   (eq. 15 as printed: zeros, the arm hanging). Here the posture at the
#   centre marker of the paper's task (exo_sim.task's inverse kinematics from
#   its nominal posture). Why: Γ̂ is a weighted mean of the cuffs' partial
#   torques, so the operator pushes about 4x Γ̂ in all; about the hanging
#   posture that, on top of the arm's own weight (~9 N·m at the shoulder
#   with the arm outstretched), put the simulated operator on Table I's
#   shoulder-flexion limit 36 % of the time in A; about the centre, 0 %
#   (docs/experiment.md). With nobody pushing, the arm goes to rest_posture:
#   choose it for the person and the task (zeros lower the arm to hanging).
/**:
  ros__parameters:
    sensors: [upper, lower, wrist]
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

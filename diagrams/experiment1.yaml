# Experiment 1 of the seed (ch. 7, Table 7.2): the object on the slide moves
# C -> B -> A -> B at 50, 75 and 100 mm/s; the robot keeps the EE at its pose relative
# to the object. Units: SI (m, s, rad) except q_start_deg.
name: experiment1
description: "Exp. 1: slide C->B->A->B at 50/75/100 mm/s (Table 7.2), robot Vel/Acc at 1/4 of max"
q_start_deg: [-29.6, 58.8, -111.6, 69.1, -36.3, -83.4, 30.5]
settle_time: 1.0
duration: 0.0
slide:
  position_c: -0.270
  position_b: 0.0
  position_a: 0.230
  speed_c_to_b: 0.050
  speed_b_to_a: 0.075
  speed_a_to_b: 0.100
  dwell: 3.0
  acceleration: 0.5
  # The slide runs along the robot base y axis, not x as SPEC §9 says: from the Table 7.1
  # home pose the arm reaches only +82 / -148 mm along base x (measured with the IK,
  # wrist-centre reach 605 mm), but +299 / -267 mm along y, which holds C..A. The home
  # pose has gamma = 89.2 deg, so the EE's (and the object's) x axis is base y: the
  # seed's "x-Achse" is read as the object's x axis.
  direction: [0.0, 1.0, 0.0]
controller:
  d: [0.335, 0.0, 0.300, 0.0, 0.305, 0.0, 0.200]
  period: 0.01
  approach_max_velocity: 0.05
  approach_max_acceleration: 0.1
  approach_max_angular_velocity: 0.2
  approach_max_angular_acceleration: 0.4
  inverse_kinematics:
    max_iterations: 10
    orientation_error: euler
    joint_limit_cost: true
robot:
  # Vel% and Acc% of the PowerCube modules: a quarter of the maximum (seed ch. 7).
  velocity_percent: 25.0
  acceleration_percent: 25.0
visual:
  # k = 1, deadband 1 mm / 1.5 deg (seed ch. 7, Exp. 1).
  gain: 1.0
  deadband_position: 0.001
  deadband_angle: 0.026179938779914945
camera:
  disturbances: default
  seed: 0
  estimator: linear

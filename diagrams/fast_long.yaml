# Issue 14: the object C -> A -> C over -270...230 mm at a constant speed of 90 % of the
# arm's own kinematic limit along that path, the modules at full speed (the seed's
# outlook, ch. 7.3), tracked by the feed-forward controller with the 100 ms camera.
#
# The limit (optiguide/tracking_limits.py; scripts/benchmark_tracking.py reports it):
# the set pose along the slide, through the loop's own per-cycle IK (joint-limit cost,
# null-space rate limit) or solved to convergence at each point, at Vel 100 %, gives a
# slide speed limit of 243 mm/s at C (joint 4, the elbow, binds; 228 mm/s without the
# joint-limit cost, joint 1), 446 mm/s at B, 567 mm/s at A. 90 % of 243 mm/s:
# 0.219 m/s. (Until 2026-12-17 the limit was read from finite differences of the
# postures, one-sided at C: 255 mm/s, hence 0.229 m/s, 94 % of the limit.) The arm's
# acceleration limit at C is 0.49 m/s^2, below the slide's 0.5 m/s^2 (the issue's).
name: fast_long
description: "Issue 14: C->A->C over -270...230 mm at 219 mm/s (90 % of the arm's limit), Vel/Acc 100 %, feed-forward controller"
settle_time: 1.0
slide:
  program: "C->A->C"
  speeds: [0.219, 0.219]
  position_c: -0.270
  position_b: 0.0
  position_a: 0.230
  acceleration: 0.5
  dwell: 2.0
  direction: [0.0, 1.0, 0.0]
controller:
  # A quicker approach than the seed's experiments (the loop is judged after it).
  approach_max_velocity: 0.1
  approach_max_acceleration: 0.2
robot:
  velocity_percent: 100.0
  acceleration_percent: 100.0
visual:
  controller: feedforward
  timing: per_diode
camera:
  disturbances: default
  seed: 0

# Issue 14: the object C -> A -> C over -270...230 mm at a constant speed of 90 % of the
# arm's own kinematic limit along that path, the modules at full speed (the seed's
# outlook, ch. 7.3), tracked by the feed-forward controller with the 100 ms camera.
#
# The limit (optiguide/tracking_limits.py; scripts/benchmark_tracking.py reports it):
# the set pose along the slide through the loop's own per-cycle IK (joint-limit cost,
# null-space rate limit), at Vel 100 %, gives a slide speed limit of 255 mm/s at C
# (joint 1 binds; 258 mm/s on the way back), 432-460 mm/s at B, 576-587 mm/s at A
# (joint 4); solved to convergence at each point: 259 mm/s at C (236 mm/s without
# the joint-limit cost). 90 % of 255 mm/s: 0.229 m/s.
name: fast_long
description: "Issue 14: C->A->C over -270...230 mm at 229 mm/s (90 % of the arm's limit), Vel/Acc 100 %, feed-forward controller"
settle_time: 1.0
slide:
  program: "C->A->C"
  speeds: [0.229, 0.229]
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

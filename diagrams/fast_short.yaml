# Issue 14: the object B -> A -> B over 0...230 mm at 400 mm/s (the arm allows about
# 432-460 mm/s at B and 576-587 mm/s at A, optiguide/tracking_limits.py), the modules at
# full speed, tracked by the feed-forward controller with the 100 ms camera. At 0.5 m/s^2
# the slide would never reach 400 mm/s on 230 mm (it needs 2 x 160 mm of ramps): here it
# accelerates at 1.0 m/s^2, 2 x 80 mm of ramps and 70 mm at constant speed each way.
name: fast_short
description: "Issue 14: B->A->B over 0...230 mm at 400 mm/s, Vel/Acc 100 %, feed-forward controller"
settle_time: 1.0
slide:
  program: "B->A->B"
  speeds: [0.400, 0.400]
  position_c: -0.270
  position_b: 0.0
  position_a: 0.230
  acceleration: 1.0
  dwell: 2.0
  direction: [0.0, 1.0, 0.0]
controller:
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

# Issue 14: the object B -> A -> B over 0...230 mm at 400 mm/s (the arm allows about
# 432-460 mm/s at B and 576-587 mm/s at A, optiguide/tracking_limits.py), the modules at
# full speed, tracked by the feed-forward controller with the 100 ms camera. At 0.5 m/s^2
# the slide would never reach 400 mm/s on 230 mm (it needs 2 x 160 mm of ramps); the arm
# at 100 % Acc allows 0.92 m/s^2 along y at B (1.0-1.65 towards A; tracking_limits.py):
# here the slide accelerates at 0.8 m/s^2, below that, 2 x 100 mm of ramps and 30 mm at
# constant speed each way (it was 1.0 m/s^2, more than the arm can follow at B).
name: fast_short
description: "Issue 14: B->A->B over 0...230 mm at 400 mm/s, Vel/Acc 100 %, feed-forward controller"
settle_time: 1.0
slide:
  program: "B->A->B"
  speeds: [0.400, 0.400]
  position_c: -0.270
  position_b: 0.0
  position_a: 0.230
  acceleration: 0.8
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

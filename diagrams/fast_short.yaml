# Issue 14: the object B -> A -> B over 0...230 mm at 400 mm/s (the arm allows 443 mm/s
# at B and 567 mm/s at A with the seed's redundancy resolution, 567 mm/s at A with the
# one below; optiguide/tracking_limits.py), the modules at full speed, tracked by the
# feed-forward controller with the 100 ms camera. At 0.5 m/s^2 the slide would never
# reach 400 mm/s on 230 mm (it needs 2 x 160 mm of ramps); the arm at 100 % Acc allows
# 0.89 m/s^2 along y at B (1.0-1.57 towards A): here the slide accelerates at 0.8 m/s^2,
# below that, 2 x 100 mm of ramps and 30 mm at constant speed each way (it was
# 1.0 m/s^2, more than the arm can follow at B).
#
# The IK spends the arm's redundancy on speed (optiguide/redundancy.py): the arm's
# acceleration limit along the slide rises from 0.89 to 1.16 m/s^2 at B and its minimum
# over B...A from 0.89 to 1.13, so TG2 (capped at the arm's limit) has 41 % more
# acceleration than the slide instead of 11 %. **Decision**, measured 2026-12-17 (judged
# with the noise-free twin, all stable; max EE error in mm at constant speed / during
# accelerations), least squares -> minimum peak rate, camera seeds 0-4: 100 ms camera
# 27.4-31.8 / 27.1-31.3 -> 22.3-22.9 / 21.8-22.6; colour camera (least squares: seeds
# 0-2, 15.7-17.5 / 17.2-18.4) -> 12.8-13.1 / 12.6-12.9; colour camera with the
# object's acceleration fed forward (least squares: seeds 0-1, 12.1-15.3 / 15.5-18.1)
# -> 1.26-2.05 / 6.4-7.9 (with TG2 closing in at a tenth of the arm's acceleration,
# visual.feedforward.object_max_acceleration 1.0, and its limits at their minimum over
# the path; since 2026-12-17 it closes at the arm's acceleration and takes the limits
# where the set pose is: 100 ms camera 9.8-11.6 / 16.2-21.2, scenario_sections.py).
# On fast_long and Exp. 1 the resolution gains nothing (the elbow
# binds at C in every posture), so they keep the seed's.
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
  inverse_kinematics:
    redundancy: minimum_peak_rate
robot:
  velocity_percent: 100.0
  acceleration_percent: 100.0
visual:
  controller: feedforward
  timing: per_diode
camera:
  disturbances: default
  seed: 0

# Exp. 2 (long range) with k = 1.2 (seed ch. 7.2).
name: experiment2_gain_1_2
description: "Exp. 2, -270...230 mm, k = 1.2; seed: wider range, still unstable at 200 mm/s"
slide: {speed_c_to_b: 0.100, speed_b_to_a: 0.150, speed_a_to_b: 0.200, direction: [0.0, 1.0, 0.0]}
visual: {gain: 1.2, deadband_position: 0.001, deadband_angle: 0.026179938779914945}

# Exp. 2 over the long range -270...230 mm at 100 / 150 / 200 mm/s (Table 7.2).
name: experiment2_long
description: "Exp. 2, -270...230 mm at 100/150/200 mm/s; seed: unstable on B->A"
slide: {speed_c_to_b: 0.100, speed_b_to_a: 0.150, speed_a_to_b: 0.200, direction: [0.0, 1.0, 0.0]}

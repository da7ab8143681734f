# Exp. 2 over the short range -100...100 mm (SPEC §9).
name: experiment2_short
description: "Exp. 2, -100...100 mm at 100/150/200 mm/s; seed: tracks, damped oscillation at rest"
slide: {position_c: -0.100, position_a: 0.100, speed_c_to_b: 0.100, speed_b_to_a: 0.150, speed_a_to_b: 0.200, direction: [0.0, 1.0, 0.0]}

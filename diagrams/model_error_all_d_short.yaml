# Every d_i of the controller 1 mm short (seed §7.1).
name: model_error_all_d_short
description: "controller d1, d3, d5, d7 each 1 mm short, object still, deadband 0; seed: unstable"
duration: 20.0
slide: {position_c: 0.0, position_b: 0.0, position_a: 0.0, direction: [0.0, 1.0, 0.0]}
controller: {d: [0.334, 0.0, 0.299, 0.0, 0.304, 0.0, 0.199]}
visual: {gain: 1.0, deadband_position: 0.0, deadband_angle: 0.0}

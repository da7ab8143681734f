# Controller kinematics with d5 = 300 mm (true 305), no deadband (seed §7.1).
name: model_error_d5_300
description: "controller d5 = 300 mm (true 305), object still, deadband 0; seed: unstable"
duration: 20.0
slide: {position_c: 0.0, position_b: 0.0, position_a: 0.0, direction: [0.0, 1.0, 0.0]}
controller: {d: [0.335, 0.0, 0.300, 0.0, 0.300, 0.0, 0.200]}
visual: {gain: 1.0, deadband_position: 0.0, deadband_angle: 0.0}

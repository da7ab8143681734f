# Object at rest, no deadband (seed ch. 7.1).
name: stationary_no_deadband
description: "object still, deadband 0; seed: robot jitters, orientation error up to 2.1 deg, stable"
duration: 20.0
slide: {position_c: 0.0, position_b: 0.0, position_a: 0.0, direction: [0.0, 1.0, 0.0]}
visual: {gain: 1.0, deadband_position: 0.0, deadband_angle: 0.0}

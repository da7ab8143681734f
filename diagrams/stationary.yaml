# Object at rest, deadband 2 mm / 2 deg (seed ch. 7.1): the robot should not move.
name: stationary
description: "object still at B, deadband 2 mm / 2 deg; seed: Delta P_o within 1 mm / 1.5 deg, robot does not move"
duration: 20.0
slide: {position_c: 0.0, position_b: 0.0, position_a: 0.0, direction: [0.0, 1.0, 0.0]}
visual: {gain: 1.0, deadband_position: 0.002, deadband_angle: 0.03490658503988659}

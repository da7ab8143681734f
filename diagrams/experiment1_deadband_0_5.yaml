# Exp. 1 with a 0.5 mm deadband (seed ch. 7.2).
name: experiment1_deadband_0_5
description: "Exp. 1, deadband 0.5 mm / 1.5 deg; seed: restless at rest, unstable on B->A"
visual: {gain: 1.0, deadband_position: 0.0005, deadband_angle: 0.026179938779914945}

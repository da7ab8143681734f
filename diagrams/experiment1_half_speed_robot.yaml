# Exp. 1 with the robot's Vel% / Acc% at half the maximum (seed ch. 7.2).
name: experiment1_half_speed_robot
description: "Exp. 1, robot Vel/Acc at 1/2 of max; seed: unstable at rest after C->B"
robot: {velocity_percent: 50.0, acceleration_percent: 50.0}

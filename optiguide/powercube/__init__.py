"""PowerCube modules: their motion model, the M5 CAN protocol, the host's drivers (the
:class:`~optiguide.powercube.robot_driver.RobotDriver` protocol) and the module emulator."""

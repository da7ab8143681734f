"""PowerCube modules: their motion model, and (later) the M5 CAN protocol."""

"""The PSD stereo camera model (seed ch. 3 and 6), pure maths, one module per job:
optics, the PSD chain, diode multiplexing, the model's parameters, the light model and
its A/D samples, a cycle's (or a colour sample's) processing to a pose, calibration.
Pure numpy and numba; the LeafSystem that runs it is optiguide.systems.stereo_camera."""

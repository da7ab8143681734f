"""The PSD stereo camera model (seed ch. 3 and 6): optics, sensor, diode multiplexing,
pose from the diodes. Pure numpy; the LeafSystem lives in optiguide.systems."""

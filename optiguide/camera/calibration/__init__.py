"""Camera calibration (seed §6.3, SPEC §5.5): the inner parameters of each camera (IKP,
§6.3.1, eq. 6.24-6.44) and the camera poses in the object frame (OKP, §6.3.2, eq.
6.45-6.53), measured through the same camera model the closed loop uses. Pure numpy.

One room per job; import from the room (nothing is re-exported here):

- ``least_squares``: the generic Levenberg-Marquardt solver and the whitening of
  correlated residuals;
- ``noise``: the chip noise the light model predicts (eq. 6.15 linearised);
- ``measurement``: the calibration's camera (10 ms settling), camera cycles with the EE
  standing still, the protocol's flange poses (aimed, flipped);
- ``intrinsic_fit``: the IKP's estimators, steps a-c and the joint refinement (eq.
  6.35-6.44);
- ``intrinsic``: the IKP in the simulated rig: design, run, result;
- ``plan``: an IKP design's expected precision before it is run (Fisher information);
- ``extrinsic``: the OKP: octagon design, camera pose fit, run, result;
- ``reconstruction``: the 3-D reconstruction check (end of §6.3.1).

The run in the simulated cell, its JSON and report: ``optiguide.experiments``
(``calibration_run``, ``calibration_report``).
"""

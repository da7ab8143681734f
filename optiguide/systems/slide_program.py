"""The slide's motion program as a source system (the PLC of seed §3)."""

from __future__ import annotations

from pydrake.systems.primitives import TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from optiguide.slide import SlideTrajectory


def slide_program_source(trajectory: SlideTrajectory) -> TrajectorySource:
    """A TrajectorySource with output (2): slide position [m] and velocity [m/s].

    The trapezoidal profile is piecewise quadratic, so the cubic Hermite spline through
    its corners (:meth:`SlideTrajectory.knots`) is the profile itself, evaluated in C++
    at the plant's 1 ms rate (a Python source would cost more than the plant step).
    """
    times, positions, velocities = trajectory.knots()
    spline = PiecewisePolynomial.CubicHermite(times, positions[None, :], velocities[None, :])
    return TrajectorySource(spline, output_derivative_order=1)

"""Small adapters for visualization."""

from __future__ import annotations

from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem

from optiguide.kinematics import pose_from_vector


class PoseVectorToTransform(LeafSystem):
    """Input pose (6) -> Output transform (RigidTransform)."""

    def __init__(self):
        super().__init__()
        self._pose = self.DeclareVectorInputPort("pose", 6)
        self.DeclareAbstractOutputPort(
            "transform", lambda: AbstractValue.Make(RigidTransform()), self._calc
        )

    def _calc(self, context, output):
        output.set_value(RigidTransform(pose_from_vector(self._pose.Eval(context))))

"""The paper's models (Sec. II): receiver kinematics, sender transition, pinhole camera.

Pure functions with exact analytic Jacobians; no filtering happens here.
"""

from fg_motioncomm.models.camera import Camera, paper_camera
from fg_motioncomm.models.joint import (
    STATE_DIM,
    observe,
    observe_jacobian,
    transition,
    transition_jacobian,
)
from fg_motioncomm.models.receiver import receiver_step, receiver_step_jacobian
from fg_motioncomm.models.sender import message_via, sender_displacement, waypoint_index

__all__ = [
    "STATE_DIM",
    "Camera",
    "observe",
    "observe_jacobian",
    "message_via",
    "paper_camera",
    "receiver_step",
    "receiver_step_jacobian",
    "sender_displacement",
    "transition",
    "transition_jacobian",
    "waypoint_index",
]

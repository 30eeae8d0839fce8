"""The drop requirement, defined once (ROS-free).

The capsule may be dropped from 40 km only when its TRUE tilt is below :data:`TILT_MAX_DEG` and
its TRUE tilt rate below :data:`TILT_RATE_MAX_DEG_S` (*Conceptual Study of Gondola Stabilization
in a Balloon System*). The plant judges every release against them, the analysis and the
campaigns count a release outside them as bad, and the arbiter's defaults hold the estimate to
them.
"""

__all__ = ["TILT_MAX_DEG", "TILT_RATE_MAX_DEG_S"]

TILT_MAX_DEG = 0.5  # [deg] capsule tilt from the vertical at the drop
TILT_RATE_MAX_DEG_S = 0.1  # [deg/s] capsule tilt rate at the drop

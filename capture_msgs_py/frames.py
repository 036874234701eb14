"""Frame ids used by every node of the capture suite.

``world`` is the paper's inertial frame F0: its origin is the base (servicer) centre of mass at
t0, axes fixed in inertial space.  All other frames are body frames that move with their body.
"""

from __future__ import annotations

#: Inertial frame F0 (paper): origin at the base COM at t0, fixed axes. Positions in m.
WORLD: str = "world"
#: Base (servicer spacecraft) body frame, origin at the base COM.
BASE_LINK: str = "base_link"
#: Manipulator end-effector frame.
END_EFFECTOR: str = "end_effector"
#: Target (tumbling object) body frame, origin at the target COM.
TARGET: str = "target"
#: Grasp point frame, fixed on the target body.
GRASP_POINT: str = "grasp_point"

ALL_FRAMES: tuple[str, ...] = (WORLD, BASE_LINK, END_EFFECTOR, TARGET, GRASP_POINT)

__all__ = ["WORLD", "BASE_LINK", "END_EFFECTOR", "TARGET", "GRASP_POINT", "ALL_FRAMES"]

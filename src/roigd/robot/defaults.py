"""Defaults of the simulated robot's execution rules, in a module without torch or pybullet.

``roigd.robot.sim_grasp`` uses them; the CLI's parser writes them in ``--help`` without
importing torch.
"""

from __future__ import annotations

DEFAULT_OPENING_MARGIN = 0.01
"""Metres the gripper opens beyond the predicted grasp width before it approaches."""

DEFAULT_MIN_HEIGHT = 0.006
"""Metres above the floor a grasp's centre must lie: the fingers stop 2 mm above it
(``GripperConfig.floor_clearance``) and need a few millimetres of the object between them."""

DEFAULT_MAX_BLOCKAGE = 0.005
"""Metres a surface seen inside a finger's footprint may rise above the finger tips' target (a few
millimetres of depth noise or of an edge the finger pushes aside). Chosen on multi-object trials
of seeds 100, 200 and 300 among 0, 0.5, 1, 2 and 3 cm (see docs/experiments.md)."""

"""Synthetic overlapping table-top scenes with owned grasps (pybullet, the ``sim`` extra).

Modules: ``objects`` (object makers, :data:`objects.CATEGORIES`), ``textures``
(table surfaces), ``camera`` (intrinsics, pose, pixel <-> 3-D), ``scene``
(table, drop and settle, render), ``grasps`` (grasp labelling), ``pose``
(image grasp + depth -> gripper pose), ``gripper`` (simulated parallel-jaw
gripper), ``writer`` (VMRD layout and rebuild records), ``generate`` (the
multi-process driver), ``stats`` (statistics and contact sheet) and
``verify`` (labels executed in simulation). Importing this package does not
import pybullet; the modules that build worlds import it when they run.
"""

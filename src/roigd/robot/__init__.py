"""The robot side: 3-D grasp poses and the simulated robot experiment.

Modules: ``pose`` (intrinsics files, image grasp + depth -> 3-D pose for real
cameras, built on :func:`roigd.synth.pose.grasp_to_pose`), ``sim_scene``
(trial scenes and their targets), ``sim_grasp`` (``roigd sim-grasp``).
Importing this package does not import pybullet.
"""

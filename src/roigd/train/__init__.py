"""Training and evaluation of the networks.

- :mod:`roigd.train.config`: :class:`TrainConfig` (SGD, schedule, validation, checkpoints, seed).
- :mod:`roigd.train.presets`: ``vmrd``, ``cornell``, ``jacquard`` (paper) and ``synth`` (CPU).
- :mod:`roigd.train.loop`: :func:`train` (resume, DDP, CSV log, PNG curves).
- :mod:`roigd.train.checkpoint`: checkpoint files (``weights_only`` loadable), :func:`load_model`.
- :mod:`roigd.train.evaluate`: predictions of a checkpoint on a split and their scores.
- :mod:`roigd.train.session`: what ``roigd train`` runs.
"""

"""The mean of a network's weights over training steps (stochastic weight averaging, beyond the paper).

``roigd train --average-from S`` keeps, beside the network that learns, the
equal-weight mean of its weights after each of the steps ``S + 1 .. T``: the
running mean ``m_n = m_(n-1) + (w_n - m_(n-1)) / n`` of every floating-point
tensor of the state dict (parameters and batch norm statistics alike, as
``roigd average`` treats two checkpoints). Integer buffers (batch norm's
``num_batches_tracked``) are not averaged: :meth:`RunningAverage.weights`
takes them from the network as it is. Tensors that do not change (the parts a
``--train-only`` run freezes) keep their values exactly.

torch's ``torch.optim.swa_utils.AveragedModel`` does the same for parameters,
but averages integer buffers with them or not at all, and keeps a second copy
of the whole module; this keeps only the state dict's floating-point tensors,
which is also what a checkpoint stores for a resume.
"""

from __future__ import annotations

import torch
from torch import nn

from roigd.errors import DataError


class RunningAverage:
    """The running mean of a network's floating-point weights.

    count: how many states the mean holds (0: none yet).
    """

    def __init__(self) -> None:
        self.count = 0
        self._mean: dict[str, torch.Tensor] = {}

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        """Add the network's current weights to the mean (the first call copies them)."""
        self.count += 1
        for key, value in model.state_dict().items():
            if not value.is_floating_point():
                continue
            if self.count == 1:
                self._mean[key] = value.detach().clone()
            else:
                mean = self._mean[key]
                mean.add_((value.detach() - mean) / self.count)

    def weights(self, model: nn.Module) -> dict[str, torch.Tensor]:
        """A state dict for ``model``: the mean on every floating-point tensor, the model's own elsewhere.

        Raises ValueError when nothing has been averaged yet.
        """
        if self.count == 0:
            raise ValueError("no weights averaged yet")
        return {key: self._mean[key].clone() if key in self._mean else value.detach().clone()
                for key, value in model.state_dict().items()}

    def state_dict(self) -> dict:
        """What a checkpoint stores to resume the mean: ``{"count": n, "mean": {name: tensor}}``."""
        return {"count": self.count, "mean": {key: value.clone() for key, value in self._mean.items()}}

    def load_state_dict(self, state: dict, model: nn.Module, source: object = None) -> None:
        """Resume a mean that :meth:`state_dict` wrote, for ``model``'s weights.

        Raises DataError (naming ``source``) when it does not fit the network.
        """
        expected = {key: value for key, value in model.state_dict().items() if value.is_floating_point()}
        try:
            count, mean = int(state["count"]), dict(state["mean"])
        except (KeyError, TypeError, ValueError):
            raise DataError(source, "the averaged weights in the checkpoint are not readable") from None
        if count > 0 and (mean.keys() != expected.keys()
                          or any(mean[k].shape != expected[k].shape for k in expected)):
            raise DataError(source, "the averaged weights in the checkpoint do not fit the network")
        self.count = count
        self._mean = {key: value.to(expected[key].device, expected[key].dtype).clone()
                      for key, value in mean.items()} if count > 0 else {}

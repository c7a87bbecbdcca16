"""``roigd train --average-from``: the running mean of the weights, in the loop, on resume and on the command line."""

from __future__ import annotations

import json

import pytest
import torch
from torch import nn

from roigd.cli.main import main
from roigd.errors import DataError, UsageError
from roigd.train.checkpoint import export_checkpoint, load_checkpoint, load_model
from roigd.train.loop import TrainOptions, train
from roigd.train.running_average import RunningAverage

from .test_cli import _train_args
from .test_loop import QUIET, _assert_same_weights, _spec, _weights


def _net() -> nn.Module:
    torch.manual_seed(0)
    return nn.Sequential(nn.Conv2d(3, 4, 3), nn.BatchNorm2d(4))


def _step(net: nn.Module, seed: int) -> None:
    """Move every weight and the batch norm statistics (as a training step would)."""
    torch.manual_seed(seed)
    with torch.no_grad():
        for p in net.parameters():
            p.add_(torch.randn_like(p))
    net.train()
    net(torch.randn(2, 3, 8, 8))


def test_the_mean_of_three_states_on_floating_tensors_and_the_latest_integer_buffers():
    net, average, states = _net(), RunningAverage(), []
    for seed in (1, 2, 3):
        _step(net, seed)
        average.update(net)
        states.append({k: v.clone() for k, v in net.state_dict().items()})
    mean = average.weights(net)
    assert average.count == 3 and mean.keys() == states[0].keys()
    for key, value in mean.items():
        if value.is_floating_point():
            expected = sum(s[key].double() for s in states) / 3
            assert torch.allclose(value.double(), expected, atol=1e-6), key
        else:
            assert torch.equal(value, states[-1][key]), key  # num_batches_tracked: the network's own
    assert int(mean["1.num_batches_tracked"]) == 3
    assert not torch.allclose(mean["0.weight"], states[-1]["0.weight"])


def test_weights_that_do_not_change_keep_their_values_exactly():
    net, average = _net(), RunningAverage()
    frozen = net[0].weight.detach().clone()
    for _ in range(5):
        average.update(net)
    assert torch.equal(average.weights(net)["0.weight"], frozen)


def test_state_round_trip_and_misfits():
    net, average = _net(), RunningAverage()
    with pytest.raises(ValueError, match="no weights"):
        average.weights(net)
    for seed in (1, 2):
        _step(net, seed)
        average.update(net)
    again = RunningAverage()
    again.load_state_dict(average.state_dict(), net, source="x.pt")
    assert again.count == 2
    _assert_same_weights(again.weights(net), average.weights(net))
    other = nn.Sequential(nn.Conv2d(3, 5, 3), nn.BatchNorm2d(5))
    with pytest.raises(DataError, match="x.pt.*do not fit"):
        RunningAverage().load_state_dict(average.state_dict(), other, source="x.pt")
    with pytest.raises(DataError, match="not readable"):
        RunningAverage().load_state_dict({"mean": {}}, net, source="x.pt")


def test_averaged_pt_is_the_mean_of_the_weights_after_the_steps_past_average_from(tiny_train, tmp_path):
    spec = _spec(tiny_train, val_every=0, steps=4, checkpoint_every=1, average_from=1)
    per_step = []
    for step in (2, 3, 4):
        run = tmp_path / f"to{step}"
        train(spec, tiny_train, None, run, TrainOptions(progress=False, stop_after=step))
        per_step.append(_weights(run / "latest.pt"))
    result = train(spec, tiny_train, None, tmp_path / "full", QUIET)
    assert result.averaged == tmp_path / "full" / "averaged.pt"
    averaged = load_checkpoint(result.averaged)
    assert averaged.step == 4 and averaged.optimizer is None and averaged.average is None
    assert averaged.metrics["averaged_steps"] == {"first": 2, "last": 4, "count": 3}
    expected = {k: (sum(w[k].double() for w in per_step) / 3).float() if v.is_floating_point() else v
                for k, v in per_step[-1].items()}
    _assert_same_weights(averaged.model, expected, atol=1e-6)
    assert load_model(result.averaged).kind == "roigd"
    latest = load_checkpoint(tmp_path / "full" / "latest.pt")
    assert latest.average["count"] == 3
    assert export_checkpoint(tmp_path / "full" / "latest.pt", tmp_path / "slim.pt").average is None


def test_a_resumed_run_averages_like_an_uninterrupted_one(tiny_train, tmp_path):
    spec = _spec(tiny_train, val_every=0, steps=4, average_from=1, train_only="grasp-head")
    train(spec, tiny_train, None, tmp_path / "full", QUIET)
    train(spec, tiny_train, None, tmp_path / "cut", TrainOptions(progress=False, stop_after=3))
    assert load_checkpoint(tmp_path / "cut" / "averaged.pt").metrics["averaged_steps"]["count"] == 2
    train(spec, tiny_train, None, tmp_path / "cut", TrainOptions(progress=False, resume=True))
    _assert_same_weights(_weights(tmp_path / "full" / "averaged.pt"), _weights(tmp_path / "cut" / "averaged.pt"))


def test_no_average_without_the_setting_and_none_past_the_last_step(tiny_train, tmp_path):
    result = train(_spec(tiny_train, val_every=0, steps=2), tiny_train, None, tmp_path / "plain", QUIET)
    assert result.averaged is None and not (tmp_path / "plain" / "averaged.pt").exists()
    assert load_checkpoint(tmp_path / "plain" / "latest.pt").average is None
    with pytest.raises(UsageError, match="--average-from 2 is not before the run's last step"):
        train(_spec(tiny_train, val_every=0, steps=2, average_from=2), tiny_train, None, tmp_path / "late", QUIET)
    assert not (tmp_path / "late").exists()
    with pytest.raises(UsageError, match="average_from must be >= 0"):
        _spec(tiny_train, average_from=-1)


def test_the_command_line_option(tiny_vmrd, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(_train_args(tiny_vmrd, out, 2, "--average-from", "0", "--json")) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["averaged"] == str(out / "averaged.pt")
    assert load_checkpoint(out / "averaged.pt").metrics["averaged_steps"] == {"first": 1, "last": 2, "count": 2}
    assert main(_train_args(tiny_vmrd, tmp_path / "late", 2, "--average-from", "2")) == 2
    assert "--average-from 2 is not before" in capsys.readouterr().err

"""Labels checked in simulation: labelled grasps lift their owner, random ones mostly do not."""

from __future__ import annotations

import json

from roigd.cli.main import main
from roigd.synth.verify import verify


def test_small_verify_run(small_set):
    report = verify(small_set, sample=8, seed=1)
    assert report.count("label") == 8 and report.count("random") == 8
    assert report.share("label") >= 0.75
    assert report.share("label") > report.share("random")


def test_verify_cli_json(small_set, capsys):
    assert main(["synth-verify", str(small_set), "--sample", "3", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["labels"] == 3 and 0.0 <= result["label_success"] <= 1.0

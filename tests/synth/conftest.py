"""A tiny synthetic data set, generated once per test session."""

from __future__ import annotations

from pathlib import Path

import pytest

pytest.importorskip("pybullet")

from roigd.synth.generate import SynthConfig, generate  # noqa: E402
from roigd.synth.scene import SceneConfig  # noqa: E402

SMALL = SceneConfig(width=320, height=240, min_objects=3, max_objects=5, overlap="high")
SMALL_RUN = SynthConfig(scenes=3, seed=11, workers=1, test_fraction=0.34, scene=SMALL)


@pytest.fixture(scope="session")
def small_run() -> SynthConfig:
    """The configuration ``small_set`` was generated with."""
    return SMALL_RUN


@pytest.fixture(scope="session")
def small_set(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("synth") / "set"
    generate(out, SMALL_RUN, progress=False)
    return out

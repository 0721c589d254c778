"""Shared fixtures for the planner tests."""

import pytest


@pytest.fixture
def small_training(monkeypatch):
    """planner.train's fixed cadence made small for tiny runs: 64 held-out scenes at each epoch's end
    (EVAL_SCENES) and a checkpoint after every epoch (CHECKPOINT_EVERY), so a run stopped after any epoch
    resumes from it."""
    import planner.train

    monkeypatch.setattr(planner.train, "EVAL_SCENES", 64)
    monkeypatch.setattr(planner.train, "CHECKPOINT_EVERY", 1)

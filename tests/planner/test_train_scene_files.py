"""Training on a mix of Scene files and synthetic scenes: the mix ratio, seeding, and exact resume."""

import json

import pytest
import torch

from planner.config import replace_path
from planner.synthetic import generate
from planner.train import TrainError, load_scene_files, scene_batch, train
from tests.planner.test_train import tiny

# 64 held-out scenes and a checkpoint after every epoch (tests/planner/conftest.py)
pytestmark = pytest.mark.usefixtures("small_training")


@pytest.fixture
def scene_file(tmp_path):
    cfg = tiny()
    scenes, _ = generate(40, 123, cfg.planner, cfg.synthetic)  # stands in for a file from `rnnplan scenes`
    path = tmp_path / "real.pt"
    scenes.save(path, meta={"source": "test"})
    return path, scenes


def test_batch_mixes_the_configured_share_of_file_scenes(scene_file):
    path, scenes = scene_file
    cfg = replace_path(replace_path(tiny(), "train.scene_files", (str(path),)), "train.real_fraction", 0.25)
    real, info = load_scene_files(cfg)
    assert info[0]["scenes"] == 40
    b = scene_batch(cfg, 0, 0, real)
    assert b.batch == cfg.train.batch_size
    n_real = round(0.25 * cfg.train.batch_size)
    tail = b[cfg.train.batch_size - n_real:]
    # every scene of the real part is one of the file's scenes
    for i in range(tail.batch):
        assert any(torch.equal(tail.centerline[i], scenes.centerline[j]) for j in range(scenes.batch))
    assert scene_batch(cfg, 0, 0, real).digest() == b.digest()  # seeded
    assert scene_batch(cfg, 0, 1, real).digest() != b.digest()


def test_resume_with_scene_files_equals_uninterrupted(tmp_path, scene_file):
    path, _ = scene_file
    cfg = replace_path(tiny(epochs=3), "train.scene_files", (str(path),))
    full = train(cfg, tmp_path / "full", progress=False)
    train(cfg, tmp_path / "cut", progress=False, stop_after_epochs=1)
    resumed = train(cfg, tmp_path / "cut", resume=True, progress=False)
    for a, b in zip(full.state_dict().values(), resumed.state_dict().values()):
        assert torch.equal(a, b)
    assert json.loads((tmp_path / "cut" / "scene_files.json").read_text())[0]["scenes"] == 40


def test_mismatched_scene_file_is_refused(tmp_path):
    cfg = tiny()
    other = replace_path(cfg.planner, "scene.n_points", 7)
    scenes, _ = generate(4, 1, other, cfg.synthetic)
    scenes.save(tmp_path / "bad.pt")
    with pytest.raises(TrainError, match="n=7"):
        load_scene_files(replace_path(cfg, "train.scene_files", (str(tmp_path / "bad.pt"),)))

"""Option libraries (hirl.options.library): spaces checked, weights frozen, unsafe or broken files refused."""

from __future__ import annotations

import json

import gymnasium as gym
import pytest
import torch
from discover_configs import loop_config

from hirl.demos import load_demos
from hirl.errors import CheckpointError
from hirl.options.library import OptionLibrary
from hirl.options.trainer import IntentionGAN


def test_library_refuses_other_spaces(tmp_path, pm_demos):
    gan = IntentionGAN(config=loop_config(tmp_path, pm_demos, steps=512), demos=load_demos(pm_demos)).learn()
    gan.to_library().save(tmp_path / "lib")
    with pytest.raises(CheckpointError, match=r"observation space .* but this env has"):
        OptionLibrary.load(tmp_path / "lib", env=gym.make("hirl/PointMass-v0", num_goals=3))


def test_library_weights_are_frozen(tmp_path, pm_demos):
    gan = IntentionGAN(config=loop_config(tmp_path, pm_demos, steps=512), demos=load_demos(pm_demos)).learn()
    lib = gan.to_library()
    before = lib.state_fingerprint()
    assert not any(p.requires_grad for p in lib.policy.parameters())
    env = gym.make("hirl/PointMass-v0")
    obs, _ = env.reset(seed=0)
    for _ in range(20):
        obs, *_ = env.step(lib.act(obs, 0, deterministic=False))
    assert lib.state_fingerprint() == before


def test_unsafe_or_broken_library_files_are_refused(tmp_path, pm_demos):
    import pickle

    gan = IntentionGAN(config=loop_config(tmp_path, pm_demos, steps=512), demos=load_demos(pm_demos)).learn()
    d = tmp_path / "lib"
    gan.to_library().save(d)

    class Evil:
        def __reduce__(self):
            return (print, ("pwned",))

    torch.save({"format": 1, "kind": "hirl-option-library", "policy": Evil()}, d / "weights.pt",
               pickle_protocol=pickle.HIGHEST_PROTOCOL)
    with pytest.raises(CheckpointError, match="refused"):
        OptionLibrary.load(d)
    (d / "weights.pt").write_bytes(b"\x00" * 100)
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        OptionLibrary.load(d)
    meta = json.loads((d / "library.json").read_text())
    meta["format"] = 99
    (d / "library.json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="newer"):
        OptionLibrary.load(d)

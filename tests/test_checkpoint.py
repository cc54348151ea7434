"""Atomic checkpoint files (hirl.checkpoint): a failed write keeps the previous one; foreign and newer files refused."""

from __future__ import annotations

import pytest
import torch

from hirl.checkpoint import load_checkpoint, save_checkpoint


def test_a_failed_checkpoint_write_keeps_the_previous_one(tmp_path, monkeypatch):
    path = tmp_path / "ck.pt"
    save_checkpoint(path, {"x": torch.ones(3)}, kind="test")

    def dies_half_way(obj, f, *a, **k):
        with open(f, "wb") as fh:
            fh.write(b"PK\x03\x04 half a zip")
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", dies_half_way)
    with pytest.raises(OSError, match="disk full"):
        save_checkpoint(path, {"x": torch.zeros(3)}, kind="test")
    monkeypatch.undo()
    assert torch.equal(load_checkpoint(path, kind="test")["x"], torch.ones(3))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ck.pt"]  # no temporary file left behind


def test_foreign_and_newer_checkpoints_are_refused(tmp_path):
    from hirl.errors import CheckpointError

    p = tmp_path / "x.pt"
    torch.save({"weights": torch.ones(2)}, p)  # a torch file, but not one of hirl's
    with pytest.raises(CheckpointError, match="not a hirl checkpoint"):
        load_checkpoint(p, kind="test")
    torch.save({"format": 99, "kind": "test"}, p)
    with pytest.raises(CheckpointError, match="newer than this hirl reads"):
        load_checkpoint(p, kind="test")
    p.write_text("just text")
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        load_checkpoint(p, kind="test")

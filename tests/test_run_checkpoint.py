"""A discover run's checkpoint (hirl.options.run_checkpoint): resume, chunked learning, refusals, wall time."""

from __future__ import annotations

import pytest
import torch
from discover_configs import loop_config

from hirl.demos import load_demos
from hirl.errors import CheckpointError
from hirl.options.trainer import IntentionGAN


def test_checkpoint_resume_continues(tmp_path, pm_demos):
    cfg = loop_config(tmp_path, pm_demos, steps=1024)
    demos = load_demos(pm_demos)
    gan = IntentionGAN(config=cfg, demos=demos).learn()
    assert (cfg.out / "checkpoint.pt").exists()
    w = {k: v.clone() for k, v in gan.adversary.discriminator.state_dict().items()}
    cfg2 = loop_config(tmp_path, pm_demos, steps=2048)
    gan2 = IntentionGAN(config=cfg2, demos=demos)
    gan2.load_checkpoint(cfg.out / "checkpoint.pt")
    for k, v in gan2.adversary.discriminator.state_dict().items():
        torch.testing.assert_close(v, w[k])
    assert gan2.learner.num_timesteps == gan.learner.num_timesteps
    gan2.learn(resume=True)
    assert gan2.learner.num_timesteps >= 2048
    assert gan2.history.steps[0] == gan.history.steps[0]  # history carried over


def test_chunked_learn_is_the_same_training(tmp_path, pm_demos):
    from stable_baselines3.common.callbacks import BaseCallback

    seen: list[int] = []

    class Probe(BaseCallback):
        def _on_step(self) -> bool:
            return True

        def _on_rollout_end(self) -> None:
            seen.append(int(self.model.num_timesteps))

    demos = load_demos(pm_demos)
    whole = IntentionGAN(config=loop_config(tmp_path / "a", pm_demos, steps=2048), demos=demos).learn().history
    gan = IntentionGAN(config=loop_config(tmp_path / "b", pm_demos, steps=2048), demos=demos)
    for _ in range(3):
        gan.learn(steps=768, callback=Probe(), checkpoint=False)  # the last call stops at config.steps
    assert gan.learner.num_timesteps == 2048 and seen == [512, 1024, 1536, 2048]
    h = gan.history
    assert h.disc_accuracy == whole.disc_accuracy and h.posterior_loss == whole.posterior_loss
    assert h.episode_returns == whole.episode_returns and h.episode_steps == whole.episode_steps


def test_checkpoint_from_another_env_is_refused(tmp_path, pm_demos, reacher_demos):
    gan = IntentionGAN(config=loop_config(tmp_path, pm_demos, steps=512), demos=load_demos(pm_demos)).learn()
    other = IntentionGAN(config=loop_config(tmp_path / "b", reacher_demos, steps=512), demos=load_demos(reacher_demos))
    with pytest.raises(CheckpointError, match="made for env hirl/PointMass-v0"):
        other.load_checkpoint(gan.checkpoint_path)


def test_periodic_checkpoint_keeps_the_wall_time(tmp_path, pm_demos):
    """A checkpoint written mid-run carries the time spent so far (a killed run's total stays right)."""
    from hirl.checkpoint import load_checkpoint

    cfg = loop_config(tmp_path, pm_demos, steps=2048, checkpoint_every=512)
    gan = IntentionGAN(config=cfg, demos=load_demos(pm_demos))
    seen = []
    real_save = gan.save_checkpoint

    def spy(path=None):
        p = real_save(path)
        seen.append(float(load_checkpoint(p, kind="hirl-discover-checkpoint")["wall_time"]))
        return p

    gan.save_checkpoint = spy  # type: ignore[method-assign]
    gan.learn()
    assert len(seen) >= 2 and seen[0] > 0 and seen == sorted(seen)


def test_a_resume_keeps_its_estep_labels_whatever_the_estep_gives_now(tmp_path, pm_demos, pm_estep, monkeypatch):
    """A resume takes the demo labels (and so the number of intentions) from its checkpoint: no E-step runs,
    so a change to the E-step since the run began cannot change the run."""
    import numpy as np
    from discover_configs import default_config

    from hirl.options import structure

    demos = load_demos(pm_demos)
    cfg = default_config(pm_estep(tmp_path / "run"), pm_demos, steps=512)
    gan = IntentionGAN(config=cfg, demos=demos).learn()
    assert gan.estep is not None and gan.segment_labels is not None
    (cfg.out / structure.ESTEP_FILE).unlink()  # no cached labelling either

    def no_estep(*a, **k):
        raise AssertionError("the E-step ran on a resume")

    monkeypatch.setattr("hirl.options.segmentation.infer_intentions", no_estep)
    again = IntentionGAN(config=default_config(tmp_path / "run", pm_demos, steps=1024, resume=True), demos=demos)
    assert again.space == gan.space
    assert again.estep is not None and again.estep.merged == gan.estep.merged
    np.testing.assert_array_equal(again.estep.labels, gan.segment_labels)
    again.learn(resume=True)
    np.testing.assert_array_equal(again.segment_labels, gan.segment_labels)
    with pytest.raises(AssertionError, match="ran on a resume"):  # a fresh run does run it
        IntentionGAN(config=default_config(tmp_path / "other", pm_demos, steps=512), demos=demos)


def _stop_at(gan: IntentionGAN, step: int):
    from stable_baselines3.common.callbacks import BaseCallback

    class StopAt(BaseCallback):  # as SIGTERM does: stop at the next rollout boundary, checkpoint written there
        def _on_step(self) -> bool:
            if self.model.num_timesteps >= step:
                gan.stop_requested = True
            return True

    return StopAt()


def _state(gan: IntentionGAN) -> dict:
    return {"learner": gan.learner.get_parameters(), "d": gan.adversary.discriminator.state_dict(),
            "post": gan.adversary.posterior.state_dict(), "history": gan.history.to_dict(), "updates": gan.updates}


@pytest.mark.parametrize("kind", ["default", "sac"])
def test_a_stopped_and_resumed_run_is_the_run_left_alone(tmp_path, pm_demos, pm_estep, kind):
    """The episodes under way are replayed (hirl.envs.episode_record): every weight, optimizer state and
    history entry after the resume is the uninterrupted run's, bit for bit."""
    from discover_configs import default_config

    demos = load_demos(pm_demos)

    def config(d, **kw):
        if kind == "sac":
            return loop_config(d, pm_demos, generator="sac", steps=800, **kw)
        return default_config(pm_estep(d), pm_demos, steps=1536, **kw)

    whole = IntentionGAN(config=config(tmp_path / "a"), demos=demos).learn()
    part = IntentionGAN(config=config(tmp_path / "b"), demos=demos)
    part.learn(callback=_stop_at(part, 500))  # mid-episode (the point mass's are 30 steps) and past SAC's start
    assert part.stopped and 500 <= part.stopped_at < (800 if kind == "sac" else 1536)
    resumed = IntentionGAN(config=config(tmp_path / "b", resume=True), demos=demos).learn(resume=True)
    assert resumed.learner.num_timesteps == whole.learner.num_timesteps
    torch.testing.assert_close(_state(resumed), _state(whole), rtol=0, atol=0, equal_nan=True)

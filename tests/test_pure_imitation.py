"""Discovery is pure imitation, checked black-box: the same seeded run trains bit-identical weights on an env
that pays a loud reward and ends episodes on a skill's success, on an env with no ground truth in ``info``,
and on demo files whose hidden labels (and recorded rewards) are deleted or permuted.

A mutation that lets any of these reach training fails here: the gate passing the env's reward on
(hirl.options.imitation.ImitationGate.step), the success ending kept (``imitation_kwargs``), the trainer
handed the labelled demos and reading them, a reward read from ``info``."""

from __future__ import annotations

import hashlib
import shutil

import gymnasium as gym
import h5py
import numpy as np
import pytest
import torch
from discover_configs import default_config

from hirl.demos import load_demos
from hirl.envs.pointmass import PointMassEnv
from hirl.options.imitation import ImitationGate, PureImitationError, imitation_env, imitation_kwargs
from hirl.options.trainer import IntentionGAN

pytestmark = pytest.mark.xdist_group("pure_imitation")

LOUD, TRUTHLESS = "hirl_test/LoudPointMass-v0", "hirl_test/TruthlessPointMass-v0"


class LoudPointMass(PointMassEnv):
    """The point mass paying 1 on every step and 1000 more where skill 0's success test holds and, with
    ``terminate_on_success``, ending the episode there: a task reward as loud as it gets."""

    def step(self, action):
        obs, _, terminated, truncated, info = super().step(action)
        hit = bool(info["skill_success"][0])
        info["is_success"] = hit
        terminated = terminated or (self.terminate_on_success and hit)
        return obs, 1.0 + 1000.0 * hit, terminated, truncated and not terminated, info


class TruthlessPointMass(PointMassEnv):
    """The point mass with no ground truth at all in ``info``."""

    def step(self, action):
        obs, reward, terminated, truncated, _ = super().step(action)
        return obs, reward, terminated, truncated, {}


for _id, _cls in ((LOUD, LoudPointMass), (TRUTHLESS, TruthlessPointMass)):
    if _id not in gym.registry:
        gym.register(id=_id, entry_point=_cls)


def _weights(gan: IntentionGAN) -> str:
    """One hash of every trained network (the generator, D, the posterior, g) and of the demos' labelling."""
    h = hashlib.sha256()
    nets = {"policy": gan.learner.policy, "disc": gan.adversary.discriminator, "post": gan.adversary.posterior}
    if gan.prior is not None:
        nets["prior"] = gan.prior
    for name, net in nets.items():
        for key, t in net.state_dict().items():
            h.update(f"{name}.{key}".encode())
            h.update(np.ascontiguousarray(t.detach().cpu().numpy()).tobytes())
    if gan.segment_labels is not None:
        h.update(np.ascontiguousarray(gan.segment_labels).tobytes())
    return h.hexdigest()


def _rewrite_labels(src, dst, how: str):
    """A copy of a demo file whose hidden labels are deleted (with every recorded reward, done flag and success
    flag) or permuted across demos (with the recorded rewards made loud)."""
    shutil.copyfile(src, dst)
    rng = np.random.default_rng(1)
    with h5py.File(dst, "r+") as f:
        demos = [f["data"][k] for k in f["data"] if k.startswith("demo_")]
        skills = [int(g.attrs["skill"]) for g in demos]
        perm = rng.permutation(len(demos))
        for g, j in zip(demos, perm, strict=True):
            if how == "deleted":
                for key in ("skill", "skill_name", "success"):
                    if key in g.attrs:
                        del g.attrs[key]
                for key in ("labels", "rewards", "dones"):
                    if key in g:
                        del g[key]
            else:
                g.attrs["skill"] = skills[j]
                if "labels" in g:
                    lab = g["labels"][()]
                    g["labels"][...] = (lab.max() - lab)  # the chained demos' per-step labels, swapped
                if "rewards" in g:
                    g["rewards"][...] = 1000.0 * rng.standard_normal(g["rewards"].shape)
        if how == "deleted":
            for key in ("demo_skills",):
                if key in f.attrs:
                    del f.attrs[key]
    return dst


def _train(tmp_path, name, demos_path, env_id=None, env_kwargs=None, **kw) -> str:
    out = tmp_path / name
    cfg = default_config(out, demos_path, **kw)
    gan = IntentionGAN(config=cfg, demos=load_demos(demos_path), env_id=env_id, env_kwargs=env_kwargs)
    gan.learn(checkpoint=False)
    return _weights(gan)


@pytest.fixture(scope="module")
def small_demos(demo_file_factory):
    return demo_file_factory("pure_pm.hdf5", "hirl/PointMass-v0", 16)


@pytest.fixture(scope="module")
def chained_demos(demo_file_factory):
    return demo_file_factory("pure_chain.hdf5", "hirl/PointMass-v0", 8, env_kwargs={"start": "staged"}, chain=True)


@pytest.mark.heavy
def test_the_default_run_learns_nothing_from_rewards_success_endings_ground_truth_or_labels(small_demos, tmp_path):
    """The default (PPO, state-dependent intentions, the E-step, the BC term): the loud env with success endings
    on demos whose labels are deleted, and the env without ground truth on demos whose labels are permuted,
    train what the plain run trains."""
    kw = {"steps": 768, "n_steps": 128, "bc_steps": 50}
    base = _train(tmp_path, "env", small_demos, **kw)
    loud = _train(tmp_path, "loud", _rewrite_labels(small_demos, tmp_path / "del.hdf5", "deleted"), LOUD,
                  {"terminate_on_success": True}, **kw)
    perm = _train(tmp_path, "perm", _rewrite_labels(small_demos, tmp_path / "perm.hdf5", "permuted"), TRUTHLESS, {},
                  **kw)
    assert (loud == base, perm == base) == (True, True)


@pytest.mark.heavy
@pytest.mark.parametrize("setting", [
    {"generator": "sac", "steps": 384, "learning_starts": 128, "disc_every": 64, "buffer_size": 2000,
     "batch_size": 32, "prior": "uniform", "segment": "none"},
    {"generator": "trpo", "bc_coef": 0.0, "prior": "uniform", "segment": "none", "bc_steps": 0},
    {"prior": "uniform", "segment": "none", "bc_steps": 0},  # the paper's configuration
], ids=["sac", "trpo", "ppo-uniform"])
def test_every_generator_and_prior_learns_nothing_from_rewards_or_labels(setting, small_demos, tmp_path):
    """The other generators (with the BC term where they take it) and the paper's configuration (the state prior
    is the default test's): the loud env with the labels deleted, and the env without ground truth with the
    labels permuted, train what the plain run trains."""
    kw = {"steps": 512, "n_steps": 128, "bc_steps": 30, **setting}
    base = _train(tmp_path, "env", small_demos, **kw)
    loud = _train(tmp_path, "loud", _rewrite_labels(small_demos, tmp_path / "del.hdf5", "deleted"), LOUD,
                  {"terminate_on_success": True}, **kw)
    perm = _train(tmp_path, "perm", _rewrite_labels(small_demos, tmp_path / "perm.hdf5", "permuted"), TRUTHLESS, {},
                  **kw)
    assert (loud == base, perm == base) == (True, True)


@pytest.mark.heavy
def test_chained_demos_learn_nothing_from_rewards_or_labels(chained_demos, tmp_path):
    """Demos that chain the skills (--segment switches): their per-step hidden labels deleted or swapped."""
    kw = {"steps": 512, "n_steps": 128, "bc_steps": 30, "segment": "switches"}
    base = _train(tmp_path, "env", chained_demos, **kw)
    loud = _train(tmp_path, "loud", _rewrite_labels(chained_demos, tmp_path / "del.hdf5", "deleted"), LOUD,
                  {"start": "staged", "terminate_on_success": True}, **kw)
    perm = _train(tmp_path, "perm", _rewrite_labels(chained_demos, tmp_path / "perm.hdf5", "permuted"), TRUTHLESS,
                  {"start": "staged"}, **kw)
    assert (loud == base, perm == base) == (True, True)


def test_the_gate_pays_nothing_passes_no_info_and_keeps_the_ground_truth_for_scoring():
    env = imitation_env(LOUD, {"terminate_on_success": True})
    assert env.unwrapped.terminate_on_success is False  # type: ignore[attr-defined]
    obs, info = env.reset(seed=0, options={"start": 0})
    assert info == {}
    expert = env.unwrapped.make_expert(0, np.random.default_rng(0))  # type: ignore[attr-defined]
    total, ended = 0.0, False
    while not ended:
        obs, r, term, trunc, info = env.step(expert(obs))
        total += r
        assert info == {}
        ended = term or trunc
    score = env.finished_episode()  # type: ignore[attr-defined]
    assert total == 0.0 and score is not None and score.success is not None and score.success[0]
    assert score.returns is not None and score.returns.shape == (2,) and score.steps > 0


def test_an_env_that_ends_episodes_on_success_is_refused():
    """An env that ends an episode on a success test without a `terminate_on_success` keyword to turn it off."""

    class Ends(gym.Wrapper):
        def step(self, action):
            obs, r, term, trunc, info = self.env.step(action)
            return obs, r, term or bool(info["skill_success"][0]), trunc, info

    env = ImitationGate(Ends(gym.make("hirl/PointMass-v0")))
    obs, _ = env.reset(seed=0)
    expert = env.unwrapped.make_expert(0, np.random.default_rng(0))  # type: ignore[attr-defined]
    with pytest.raises(PureImitationError, match="success test of goal0"):
        for _ in range(200):
            obs, *_ = env.step(expert(obs))
    assert imitation_kwargs("hirl/MultiWalker-v0", {}) == {}  # no such keyword: nothing added


def test_a_reward_that_reaches_the_learner_stops_the_run(small_demos, tmp_path, monkeypatch):
    """Past the gate, the callback's guard: an env stack that pays anything stops the run by name."""
    monkeypatch.setattr(ImitationGate, "step", lambda self, a: (*self.env.step(a)[:4], {}))
    cfg = default_config(tmp_path, small_demos, steps=256, n_steps=128, bc_steps=0, segment="none",
                         prior="uniform")
    gan = IntentionGAN(config=cfg, demos=load_demos(small_demos), env_id=LOUD, env_kwargs={})
    with pytest.raises(PureImitationError, match="paid the learner a reward"):
        torch.manual_seed(0)
        gan.learn(checkpoint=False)

"""The end-of-run warnings of an incomplete split (hirl.diagnose), each on a library made to show it."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import torch

from hirl.diagnose import split_warnings
from hirl.options.intention import IntentionSpace
from hirl.options.networks import IntentionPosterior


def _library(*, loss: float, labels: np.ndarray, success: list[list[float]] | None, sharp: bool, k: int = 3):
    torch.manual_seed(0)
    post = IntentionPosterior(2, 1, num_intentions=k)
    if sharp:  # sure on the demos: p(i|s,a) puts nearly all its mass on intention (s_0 > 0)
        with torch.no_grad():
            for p in post.parameters():
                p.zero_()
            post.net[-1].bias.copy_(torch.tensor([20.0] + [0.0] * (k - 1)))
    metrics = None if success is None else {"success_matrix": success, "skills": [f"goal{j}" for j in range(k)]}
    return SimpleNamespace(intention=IntentionSpace(num_intentions=k), config={"lambda_i": 0.2, "segment": "none"},
                           history={"posterior_loss": [1.0, loss]}, posterior=post, metrics=metrics,
                           segment=lambda obs, act, *a, **kw: labels)


def test_each_sign_of_an_incomplete_split_is_named_and_a_sound_split_is_quiet():
    rng = np.random.default_rng(0)
    demos = SimpleNamespace(obs=rng.normal(size=(300, 2)).astype(np.float32),
                            actions=rng.normal(size=(300, 1)).astype(np.float32), episode=None)
    even = np.repeat(np.arange(3), 100)
    eye = np.eye(3).tolist()
    assert split_warnings(_library(loss=0.01, labels=even, success=eye, sharp=True), demos) == []
    # sure on its rollouts (loss 0.01 < log 3 / 10), unsure on the demos (an untrained posterior: ~log 3)
    (w,) = split_warnings(_library(loss=0.01, labels=even, success=eye, sharp=False), demos)
    assert "not on the demos" in w and f"{math.log(3):.2f}" in w
    # unsure on its rollouts too (0.9 > log 3 / 2): the intentions behave alike
    (w,) = split_warnings(_library(loss=0.9, labels=even, success=eye, sharp=False), demos)
    assert "even on the policy's own rollouts" in w
    # an intention the demos' labelling does not use
    (w,) = split_warnings(_library(loss=0.01, labels=np.repeat([0, 1], 150), success=eye, sharp=True), demos)
    assert "intention(s) [2]" in w
    # two intentions at goal 0, none at goal 2
    overlap = [[1.0, 0.0, 0.0], [0.9, 0.0, 0.0], [0.0, 1.0, 0.0]]
    (w,) = split_warnings(_library(loss=0.01, labels=even, success=overlap, sharp=True), demos)
    assert "['goal0']" in w and "['goal2']" in w
    # no intention reaches goal 1 half the time, and no goal has two (Reacher-5, one E-step start, seed 0)
    missing = [[1.0, 0.0, 0.0], [0.0, 0.32, 0.06], [0.0, 0.0, 0.8]]
    (w,) = split_warnings(_library(loss=0.01, labels=even, success=missing, sharp=True), demos)
    assert "no intention succeeds at goal1" in w and "intention 1, in 32%" in w
    # one intention does two skills (the paper's configuration on the gripper-pusher)
    both = [[1.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]]
    (w,) = split_warnings(_library(loss=0.01, labels=even, success=both, sharp=True), demos)
    assert "intention 0 succeeds at ['goal0', 'goal1']" in w
    # one intention mixes two goals (Reacher-3, K = 3, seed 0: the E-step put two targets' demos in it)
    lumped = [[1.0, 0.0, 0.0], [0.0, 0.16, 0.72], [0.0, 0.76, 0.0]]
    weak, w = split_warnings(_library(loss=0.01, labels=even, success=lumped, sharp=True), demos)
    assert "intention 1: goal2 in 72% and goal1 in 16%" in w and "--estep-clusters 3K" in w
    assert "served weakly: goal1 in 76% of its episodes (intention 2); goal2 in 72%" in weak
    # every goal has its own option, one of them weak (Reacher-6, seed 0: its demos held a neighbour's too)
    (w,) = split_warnings(_library(loss=0.01, labels=even, success=[[1, 0, 0], [0, 1, 0], [0, 0, 0.58]],
                                   sharp=True), demos)
    assert w.startswith("a skill is served weakly: goal2 in 58% of its episodes (intention 2)")
    two_ways = _library(loss=0.01, labels=even, success=[[1, 0, 0], [0, 1, 0], [0, 0, 0.58]], sharp=True)
    two_ways.metrics["per_skill_success_by_prior"] = [1.0, 1.0, 0.9]  # g's pick among goal2's options serves it
    assert split_warnings(two_ways, demos) == []
    # a weaker but separate split is not a mix
    sloppy = [[0.85, 0.05, 0.0], [0.0, 0.8, 0.02], [0.0, 0.0, 0.95]]
    assert split_warnings(_library(loss=0.01, labels=even, success=sloppy, sharp=True), demos) == []
    # the GAIL baseline has no intentions to tell apart
    gail = _library(loss=0.01, labels=np.zeros(300, int), success=overlap, sharp=False)
    gail.config["lambda_i"] = 0.0
    assert split_warnings(gail, demos) == []


def test_a_library_with_fewer_intentions_than_asked_says_which_merge_made_it():
    """The rough two-skill case: the E-step merged all its groups, the policy has one intention doing both
    skills at 0.70 / 0.76, and nothing else would be said (one intention: no posterior to read)."""
    rng = np.random.default_rng(0)
    demos = SimpleNamespace(obs=rng.normal(size=(100, 2)).astype(np.float32),
                            actions=rng.normal(size=(100, 1)).astype(np.float32), episode=None)
    one = _library(loss=0.0, labels=np.zeros(100, int), success=[[0.70, 0.76]], sharp=True, k=1)
    one.metrics["skills"] = ["grasp", "push"]
    one.config.update(intentions=2, merge_threshold=1.0)
    one.history["segment_stats"] = {"estep/merged": "0+1+2+3"}
    first, *rest = split_warnings(one, demos)
    assert first.startswith("the policy has 1 intention for --intentions 2: the E-step merged its groups 0+1+2+3 "
                            "(--merge-threshold 1.0)") and "lower --merge-threshold" in first
    assert any("intention 0 succeeds at ['grasp', 'push']" in w for w in rest)
    two = _library(loss=0.01, labels=np.repeat([0, 1], 50), success=np.eye(2).tolist(), sharp=True, k=2)
    two.config.update(intentions=2)
    assert split_warnings(two, demos) == []  # as many as asked: quiet

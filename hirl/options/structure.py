"""What a run learns of the demos before the GAN starts, a part of :class:`IntentionGAN`: their labels
(the E-step of ``--segment``), the state-dependent prior g(i|s) fitted to them, and the BC warm start."""

from __future__ import annotations

import dataclasses
import io
import json
from pathlib import Path
from typing import Any

import numpy as np
import torch
from stable_baselines3 import SAC
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.vec_env import VecEnv

from hirl.config import DiscoverConfig, DiscoverSettings
from hirl.demos import DemoSet
from hirl.options.bc import BCTerm
from hirl.options.intention import IntentionSpace
from hirl.options.networks import IntentionPosterior
from hirl.options.segmentation import (
    MERGE_APART,
    MERGE_MIN_HALF,
    MERGE_SURE,
    PICK_OUTLIERS,
    STARTS,
    Segmentation,
    groups_of_text,
)

ESTEP_FILE = "estep.npz"
"""The E-step's labels in a run's --out (written once, atomically; a resume reads them instead of rerunning)."""


MERGE_RULE = (f"complete linkage over intentions of {2 * MERGE_MIN_HALF} or more episodes; over {MERGE_SURE} "
              f"of the threshold, joins at most {MERGE_APART} of the cheapest pair to any other group; the threshold "
              "only below --intentions groups, and the last two only under the sure share")
"""Part of the E-step cache's key, with the k-means starts (``STARTS``) and ``START_PICK``: labels merged
by an earlier rule (each merged group refitted and scored as one policy), from other starts or picked among them
another way are not read back by a new run. A resume takes its labels from its checkpoint, whatever the rule
(:func:`checkpoint_segmentation`)."""
START_PICK = ("held-out log-likelihood per pair, Gaussian with a uniform share of "
              f"{PICK_OUTLIERS}, each distinct partition refined once")
"""How the E-step picks among its starts (:meth:`hirl.options.estep.EStep.score`)."""


def checkpoint_segmentation(ck: dict[str, Any]) -> Segmentation | None:
    """The E-step's labels a checkpoint trained with (None: it has none), so a resume keeps the run's
    intentions whatever the E-step would give today."""
    if "segment_labels" not in ck:
        return None
    stats = json.loads(ck.get("segment_stats") or "{}")
    return Segmentation(labels=ck["segment_labels"].numpy().astype(np.int64),
                        log_likelihood=float(stats.get("estep/log_likelihood", float("nan"))),
                        iterations=int(stats.get("estep/iterations", 0)),
                        merged=groups_of_text(str(stats.get("estep/merged", ""))))


def label_episodes(settings: DiscoverSettings, demos: DemoSet, out: Path | None = None) -> Segmentation:
    """The E-step of ``--segment episodes`` over ``settings.estep_k`` intentions, merged, its labels renumbered
    0..K'-1 (K' the groups left: the policy's number of intentions). Cached in ``out/estep.npz`` under a key of
    the settings and demos it depends on. Leaves torch's random state as it found it."""
    from hirl.checkpoint import atomic_write_bytes
    from hirl.options.segmentation import infer_intentions

    key = json.dumps({"demos_sha256": demos.sha256(), "k": settings.estep_k, "floor": settings.intentions,
                      "seed": settings.seed,
                      "merge_threshold": settings.merge_threshold, "merge": MERGE_RULE,
                      "starts": list(STARTS), "pick": START_PICK})
    path = out / ESTEP_FILE if out is not None else None
    if path is not None and path.exists():
        with np.load(path) as f:
            if str(f["key"]) == key:
                return Segmentation(labels=f["labels"].astype(np.int64), **json.loads(str(f["meta"])))
    with torch.random.fork_rng():
        seg = infer_intentions(demos.obs, demos.actions, demos.episode, settings.estep_k, seed=settings.seed,
                               merge_threshold=settings.merge_threshold, merge_floor=settings.intentions)
    seg = dataclasses.replace(seg, labels=np.searchsorted(np.unique(seg.labels), seg.labels).astype(np.int64))
    if path is not None:
        buf = io.BytesIO()
        meta = {f.name: getattr(seg, f.name) for f in dataclasses.fields(seg) if f.name != "labels"}
        np.savez(buf, labels=seg.labels, key=np.array(key), meta=np.array(json.dumps(meta)))
        atomic_write_bytes(path, buf.getvalue())
    return seg


class DemoStructure:
    """The demo-side steps of :class:`~hirl.options.trainer.IntentionGAN` (a mixin: the attributes below are
    the run's, set by its constructor)."""

    config: DiscoverConfig
    settings: DiscoverSettings
    demos: DemoSet
    learner: BaseAlgorithm
    venv: VecEnv
    space: IntentionSpace
    posterior: IntentionPosterior
    post_opt: torch.optim.Optimizer
    expert_obs: torch.Tensor
    expert_act: torch.Tensor
    rng: np.random.Generator
    obs_dim: int
    segment_labels: np.ndarray | None
    segment_stats: dict[str, float]
    prior: Any
    bc_curve: list[float]
    _structured: bool
    estep: Segmentation | None
    bc: BCTerm

    def infer_structure(self) -> dict[str, float]:
        """Label the demo pairs (``--segment``: the E-step on the demo episodes, or a Gaussian mixture), fit the
        state-dependent prior g(i|s) to the labels (``--prior state``) and hand it to the rollout envs. Called
        once, before the warm start; a checkpoint keeps the result. Returns what it measured (the trainer's demos
        carry no hidden labels: scoring the labelling against them is the caller's, e.g. ``hirl discover``)."""
        c = self.config
        mode = c.segment_mode
        stats: dict[str, float] = {}
        if mode in ("episodes", "switches"):
            from hirl.options.segmentation import groups_text, infer_intentions

            if mode == "episodes":  # the constructor's (it sets K)
                assert self.estep is not None
                seg = self.estep
            else:
                seg = infer_intentions(self.demos.obs, self.demos.actions, self.demos.episode,
                                       self.space.num_intentions, seed=c.seed, switches=True,
                                       switch_cost=c.switch_cost)
            self.segment_labels = seg.labels
            stats.update({"estep/log_likelihood": seg.log_likelihood, "estep/iterations": float(seg.iterations),
                          "estep/clusters": float(c.estep_k),
                          "estep/intentions_used": float(len(np.unique(seg.labels)))})
            if seg.merged:  # e.g. "0+3, 1+2+5": the E-step's clusters merged into the first of each group
                stats["estep/merged"] = groups_text(seg.merged, ", ")  # type: ignore[assignment]
        elif mode == "gmm":
            from hirl.options.warmstart import gmm_segments

            self.segment_labels = gmm_segments(self.demos.obs, self.demos.actions, self.space.num_intentions, c.seed)
        if c.state_prior and self.segment_labels is not None:
            from hirl.options.prior import IntentionPrior

            self.prior = IntentionPrior(self.obs_dim, self.space.num_intentions, c.posterior_hidden)
            stats.update(self.prior.fit(self.demos.obs, self.segment_labels, self.demos.episode, seed=c.seed))
            self._push_prior()
        self.segment_stats = stats
        self._structured = True
        return stats

    def _push_prior(self) -> None:
        fn = self.prior.numpy_fn() if self.prior is not None else None
        self.venv.env_method("set_prior", fn, self.settings.termination, self.settings.explore)

    def warm_start(self) -> list[float]:
        """The unsupervised BC warm start (``config.bc_steps``): each pair cloned into its label's intention
        where the demos are labelled (and the posterior pre-trained on the labels); else a mixture over the
        intentions when lambda_I > 0, plain BC of every intention when lambda_I = 0."""
        from hirl.options.warmstart import warm_start

        c = self.config
        if not self._structured:
            self.infer_structure()
        policy = self.learner.policy
        params = self.learner.actor.parameters() if isinstance(self.learner, SAC) else policy.parameters()
        opt = torch.optim.Adam(params, lr=1e-3)
        acts = self.bc.expert_act_learner.numpy()
        labels = self.segment_labels
        if labels is not None:
            self.segment_stats.update(self.pretrain_posterior(labels))
        self.bc_curve = warm_start(policy, opt, self.demos.obs, acts, self.space, labels=labels,
                                   mixture=c.lambda_i > 0, steps=c.bc_steps, batch=c.batch_size, rng=self.rng)
        return self.bc_curve

    def pretrain_posterior(self, labels: np.ndarray) -> dict[str, float]:
        """Fit p(i|s,a) to a labelling of the expert pairs (``bc_steps`` Adam steps)."""
        c = self.config
        code = torch.as_tensor(self.space.label_codes(labels))
        stats: dict[str, float] = {}
        for _ in range(c.bc_steps):
            idx = torch.as_tensor(self.rng.integers(0, len(labels), size=min(c.batch_size, len(labels))))
            loss, stats = self.posterior.loss(self.expert_obs[idx], self.expert_act[idx], code[idx])
            self.post_opt.zero_grad()
            loss.backward()
            self.post_opt.step()
        self.bc.posterior_changed()
        return stats

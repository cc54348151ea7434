"""What a run learns of the demos before the GAN starts, a part :class:`IntentionGAN` holds: their labels
(the E-step of ``--segment``) and the state-dependent prior g(i|s) fitted to them (:class:`DemoStructure`)."""

from __future__ import annotations

import dataclasses
import io
import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

from hirl.config import DiscoverConfig, DiscoverSettings
from hirl.demos import DemoSet
from hirl.errors import HirlError
from hirl.options.intention import IntentionSpace
from hirl.options.segmentation import (
    MERGE_APART,
    MERGE_MIN_HALF,
    MERGE_NEAR,
    MERGE_OVERLAP,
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
              "only below --intentions groups, and the last two only under the sure share; a join that is not sure "
              f"also needs every pair across to overlap by {MERGE_OVERLAP} (held-out episodes losing under "
              f"{MERGE_NEAR} of the mean)")
"""Part of the E-step cache's key, with the k-means starts (``STARTS``) and ``START_PICK``: labels merged
by an earlier rule (each merged group refitted and scored as one policy), from other starts or picked among them
another way are not read back by a new run. A resume takes its labels from its checkpoint, whatever the rule
(:func:`checkpoint_segmentation`)."""
START_PICK = ("held-out log-likelihood per pair, Gaussian with a uniform share of "
              f"{PICK_OUTLIERS}, each distinct partition refined once")
"""How the E-step picks among its starts (:meth:`hirl.options.estep.EStep.score`)."""


DOUBT_RULE = ("each episode scored by every group's policy fitted on the other half of that group's episodes; in "
              "doubt where another group's beats its own, at most half of a group")
"""How ``--doubtful skip`` / ``relabel`` picks the episodes in doubt (part of the E-step cache's key)."""


def checkpoint_segmentation(ck: dict[str, Any]) -> Segmentation | None:
    """The E-step's labels a checkpoint trained with (None: it has none), so a resume keeps the run's
    intentions whatever the E-step would give today."""
    if "segment_labels" not in ck:
        return None
    stats = json.loads(ck.get("segment_stats") or "{}")
    return Segmentation(labels=ck["segment_labels"].numpy().astype(np.int64),
                        log_likelihood=float(stats.get("estep/log_likelihood", float("nan"))),
                        iterations=int(stats.get("estep/iterations", 0)),
                        merged=groups_of_text(str(stats.get("estep/merged", ""))),
                        doubtful=json.loads(ck.get("segment_doubtful") or "[]"))


def label_episodes(settings: DiscoverSettings, demos: DemoSet, out: Path | None = None) -> Segmentation:
    """The E-step of ``--segment episodes`` over ``settings.estep_k`` intentions, merged, its labels renumbered
    0..K'-1 (K' the groups left: the policy's number of intentions). Cached in ``out/estep.npz`` under a key of
    the settings and demos it depends on. Leaves torch's random state as it found it."""
    from hirl.checkpoint import atomic_write_bytes
    from hirl.options.segmentation import infer_intentions

    key = json.dumps({"demos_sha256": demos.sha256(), "k": settings.estep_k, "floor": settings.intentions,
                      "seed": settings.seed,
                      "merge_threshold": settings.merge_threshold, "merge": MERGE_RULE,
                      "starts": list(STARTS), "pick": START_PICK,
                      **({"doubtful": [settings.doubtful, DOUBT_RULE]} if settings.doubtful != "keep" else {}),
                      **({"obs_std_floor": settings.obs_std_floor} if settings.obs_std_floor else {})})
    path = out / ESTEP_FILE if out is not None else None
    if path is not None and path.exists():
        with np.load(path) as f:
            if str(f["key"]) == key:
                return Segmentation(labels=f["labels"].astype(np.int64), **json.loads(str(f["meta"])))
    with torch.random.fork_rng():
        seg = infer_intentions(demos.obs, demos.actions, demos.episode, settings.estep_k, seed=settings.seed,
                               merge_threshold=settings.merge_threshold, merge_floor=settings.intentions,
                               obs_std_floor=settings.obs_std_floor)
    seg = dataclasses.replace(seg, labels=np.searchsorted(np.unique(seg.labels), seg.labels).astype(np.int64))
    if settings.doubtful != "keep":
        from hirl.options.estep import EStep

        with torch.random.fork_rng():
            torch.manual_seed(settings.seed)
            e = EStep(demos.obs, demos.actions, demos.episode, int(seg.labels.max()) + 1, seed=settings.seed,
                      obs_std_floor=settings.obs_std_floor)
            moves = e.doubtful_episodes(seg.labels)
        labels = seg.labels.copy()
        if settings.doubtful == "relabel":
            for i, to in moves.items():
                labels[e.bounds[i][0]:e.bounds[i][1]] = to
        seg = dataclasses.replace(seg, labels=labels, doubtful=list(moves))
    if path is not None:
        buf = io.BytesIO()
        meta = {f.name: getattr(seg, f.name) for f in dataclasses.fields(seg) if f.name != "labels"}
        np.savez(buf, labels=seg.labels, key=np.array(key), meta=np.array(json.dumps(meta)))
        atomic_write_bytes(path, buf.getvalue())
    return seg


class DemoStructure:
    """The demos' structure a run trains with: the demo pairs' intentions (``--segment``; None: no labelling),
    g(i|s) fitted to them (``--prior state``; None: uniform) and what labelling and fitting measured. Made
    once per run (:meth:`infer`, or :meth:`restore` from a checkpoint); it reads only the demos' pairs and
    episodes, never their hidden labels."""

    def __init__(self, config: DiscoverConfig, demos: DemoSet, space: IntentionSpace, obs_dim: int,
                 estep: Segmentation | None):
        """``estep``: the E-step's labelling of ``--segment episodes`` (made before the trainer's networks, as it
        sets their number of intentions)."""
        self.config, self.demos, self.space, self.obs_dim, self.estep = config, demos, space, obs_dim, estep
        self.labels: np.ndarray | None = None
        self.bc_rows: torch.Tensor | None = None
        """The demo pairs the BC warm start, the BC term and the posterior's label training draw from
        (``--doubtful skip``: all but those of the episodes in doubt); None: every pair."""
        self.stats: dict[str, float] = {}
        self.prior: Any = None
        """An :class:`~hirl.options.prior.IntentionPrior`, or None."""
        self.done = False
        self._codes: tuple[np.ndarray, torch.Tensor] | None = None  # (the labels, their codes)

    @classmethod
    def for_run(cls, config: DiscoverConfig, demos: DemoSet, out: Path | None = None,
                checkpoint: dict[str, Any] | None = None) -> DemoStructure:
        """The structure a run of ``config`` trains with, before its networks: with ``--segment episodes`` the
        E-step's labels (a resume's ``checkpoint`` keeps those it trained with; else cached in ``out``), which
        set the number of intentions; g(i|s) is fitted by :meth:`infer` (or restored) once the run starts."""
        from hirl.options.learners import intention_space_of

        demos = demos.unlabelled()  # pure imitation: the structure never holds the hidden labels
        space, estep = intention_space_of(config), None
        if config.segment_mode == "episodes":
            estep = (checkpoint_segmentation(checkpoint) if checkpoint is not None else None) or label_episodes(
                config, demos, out)
            if space.categorical:  # a continuous intention anchors each group on a code of its own
                space = IntentionSpace(num_intentions=int(estep.labels.max()) + 1)
        return cls(config, demos, space, int(demos.obs.shape[1]), estep)

    def codes(self) -> torch.Tensor:
        """The codes of the demo pairs' labels (one-hot, or a continuous intention's anchor per group:
        :meth:`~hirl.options.intention.IntentionSpace.label_codes`; computed once per labelling)."""
        if self.labels is None:
            raise HirlError("bc_codes 'segment' needs labels of the demos (--segment episodes, switches or gmm)")
        if self._codes is None or self._codes[0] is not self.labels:
            self._codes = (self.labels, torch.as_tensor(self.space.label_codes(self.labels)))
        return self._codes[1]

    def infer(self) -> dict[str, float]:
        """Label the demo pairs (the E-step on the demo episodes, the switching E-step, or a Gaussian mixture)
        and fit g(i|s) to the labels. Returns what it measured (scoring the labelling against the hidden labels
        is the caller's, e.g. ``hirl discover``)."""
        c = self.config
        mode = c.segment_mode
        stats: dict[str, float] = {}
        if mode in ("episodes", "switches"):
            from hirl.options.segmentation import groups_text, infer_intentions

            if mode == "episodes":
                assert self.estep is not None
                seg = self.estep
            else:
                seg = infer_intentions(self.demos.obs, self.demos.actions, self.demos.episode,
                                       self.space.num_intentions, seed=c.seed, switches=True,
                                       switch_cost=c.switch_cost)
            self.labels = seg.labels
            self._skip_doubtful()
            if c.doubtful != "keep":  # (only with --segment episodes: the config says so)
                stats["estep/doubtful_episodes"] = float(len(seg.doubtful))
            stats.update({"estep/log_likelihood": seg.log_likelihood, "estep/iterations": float(seg.iterations),
                          "estep/clusters": float(c.estep_k),
                          "estep/intentions_used": float(len(np.unique(seg.labels)))})
            if seg.merged:  # e.g. "0+3, 1+2+5": the E-step's clusters merged into the first of each group
                stats["estep/merged"] = groups_text(seg.merged, ", ")  # type: ignore[assignment]
        elif mode == "gmm":
            from hirl.options.warmstart import gmm_segments

            self.labels = gmm_segments(self.demos.obs, self.demos.actions, self.space.num_intentions, c.seed)
        if c.state_prior and self.labels is not None:
            self.prior = self._new_prior()
            stats.update(self.prior.fit(self.demos.obs, self.labels, self.demos.episode, seed=c.seed))
        self.stats = stats
        self.done = True
        return stats

    def restore(self, labels: np.ndarray | None, stats: dict[str, float], prior_state: dict[str, Any] | None) -> None:
        """The structure a checkpoint holds (``prior_state``: g's weights)."""
        if labels is not None:
            self.labels, self.stats = labels, stats
            self._skip_doubtful()
        if prior_state is not None:
            self.prior = self._new_prior()
            self.prior.load_state_dict(prior_state)
        self.done = True

    @property
    def doubtful(self) -> list[int]:
        """The episodes whose labels the BC and the posterior skip (``--doubtful skip``; empty: none)."""
        return list(self.estep.doubtful) if self.estep is not None and self.bc_rows is not None else []

    def _skip_doubtful(self) -> None:
        """``--doubtful skip``: leave the E-step's doubtful episodes out of :attr:`bc_rows` (a labelling that is
        not the episodes' E-step's has none)."""
        self._set_doubtful(self.estep.doubtful if self.estep is not None and self.config.doubtful == "skip" else [])

    def _set_doubtful(self, episodes: list[int]) -> None:
        if not episodes:
            self.bc_rows = None
            return
        from hirl.options.segments import episode_bounds

        keep = np.ones(len(self.demos.obs), bool)
        bounds = episode_bounds(self.demos.episode)
        for i in episodes:
            keep[bounds[i][0]:bounds[i][1]] = False
        self.bc_rows = torch.as_tensor(np.flatnonzero(keep))

    def _new_prior(self) -> Any:
        from hirl.options.prior import IntentionPrior

        return IntentionPrior(self.obs_dim, self.space.num_intentions, self.config.posterior_hidden)

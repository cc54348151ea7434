"""Whether a discovery run's own monitoring says its split of the demos is incomplete, and what to try.

Read at the end of ``hirl discover`` (no hidden labels are read; the evaluation's success tests, where the
run scored itself, are the env's):

- **the posterior cannot tell the intentions apart, even on the policy's own rollouts**: its training loss
  at the end is over half of log K, so the intentions behave alike (the paper's collapse).
- **the posterior is sure on the rollouts but unsure on the demos**: p(i|s,a) tells the policy's intentions
  apart (its training loss at the end is under a tenth of log K), yet on the demonstration pairs its mean
  entropy is over half of log K. The intentions then differ in ways the demos do not: the intention cost
  was met by behaviour the demos never show, not by the demos' skills.
- **an intention the demos do not use**: the labelling of the demos (the run's segmentation, or argmax
  p(i|s,a) per pair) gives it under a quarter of its fair share 1/K (the intentions the E-step merged into
  others, ``--merge-threshold``, are left out: the demos were meant to use fewer).
- **intentions that overlap in behaviour** (where the run scored itself): one intention succeeds at several
  skills (it does the whole task, not one option of it), or two succeed at the same skill while another
  skill has none that succeeds at it.
- **a skill that has no option** (where the run scored itself): no intention succeeds at it in half its
  episodes, and no other skill has two.
- **a skill served weakly** (where the run scored itself): a skill some intention succeeds at in half its
  episodes or more, but under 80 % by its best intention (by g(i|s_0)'s pick where several do it): an
  intention given some of a neighbouring skill's demos can reach its own goal in part of its episodes and no
  goal in the rest, which no warning above names.
- **an intention that mixes skills** (where the run scored itself): its episodes succeed at one skill in
  most of them but under 90 %, and at another in 10 % or more: the labelling put two skills' demos in one
  intention, which nothing in the likelihoods shows.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

SURE_ON_ROLLOUTS = 0.1
"""The posterior's final loss on the rollouts, as a fraction of log K, under which it is 'sure'."""
UNSURE_ON_DEMOS = 0.5
"""Its mean entropy on the demo pairs, as a fraction of log K, over which it is 'unsure'."""
ALIKE_ON_ROLLOUTS = 0.5
"""Its final loss on the rollouts, as a fraction of log K, over which it cannot tell the intentions apart."""
UNUSED_SHARE = 0.25
"""An intention the demos' labelling gives under this fraction of 1/K is 'unused'."""
WEAK_SKILL = 0.8
"""A covered skill whose best intention (or g's pick among its intentions) succeeds under this is served weakly."""
MIXED_SECOND = 0.1
"""An intention whose episodes succeed at a second skill this often (and at its first under 90 %) mixes skills."""

REMEDY = ("remedies: more --steps; --prior state with --segment episodes (demos of one skill each) or --segment "
          "switches (demos that chain skills), the default labelling; a --bc-steps warm start; another --seed")


def posterior_entropy(posterior: Any, obs: np.ndarray, actions: np.ndarray) -> float:
    """Mean entropy (nats) of a categorical p(i|s,a) over the given pairs."""
    with torch.no_grad():
        logp = torch.log_softmax(posterior(torch.as_tensor(obs, dtype=torch.float32),
                                           torch.as_tensor(actions, dtype=torch.float32)), -1)
    return float(-(logp.exp() * logp).sum(-1).mean())


def merged_away(library: Any) -> set[int]:
    """The intentions the run's E-step merged into another (all of each merged group but its first); none where
    the policy got one intention per group left (libraries that record ``estep/clusters``)."""
    stats = library.history.get("segment_stats") or {}
    if "estep/clusters" in stats:
        return set()
    text = stats.get("estep/merged") or ""
    return {int(i) for g in text.split(",") if g.strip() for i in g.strip().split("+")[1:]}


def split_warnings(library: Any, demos: Any, labels: np.ndarray | None = None) -> list[str]:
    """The warnings of the module docstring for a categorical ``library`` trained on ``demos`` (``labels``:
    the run's own labelling of the demo pairs; default argmax p(i|s,a) per pair). Empty when all is well or
    the library has one intention or continuous ones."""
    k = library.intention.num_intentions if library.intention.categorical else 0
    out: list[str] = []
    asked = int(library.config.get("intentions") or 0)
    if library.intention.categorical and 0 < k < asked:
        stats = library.history.get("segment_stats") or {}
        merged = stats.get("estep/merged")
        how = (f"the E-step merged its groups {merged} (--merge-threshold {library.config.get('merge_threshold')})"
               if merged else "the E-step found fewer groups")
        out.append(f"the policy has {k} intention{'s' if k != 1 else ''} for --intentions {asked}: {how}, taking "
                   f"them for one behaviour each; if the demos hold {asked} skills, a lower --merge-threshold "
                   "(0: no merge) or more demos per skill")
    if k < 1 or float(library.config.get("lambda_i") or 0.0) <= 0:  # GAIL: no intentions to tell apart
        return out
    if k < 2:  # one intention: nothing for the posterior to tell apart, but its success can still be read
        _success_warnings(library, out)
        return out
    log_k = math.log(k)
    losses = [x for x in library.history.get("posterior_loss", []) if x == x]
    h_demo = posterior_entropy(library.posterior, demos.obs, demos.actions)
    if losses and losses[-1] > ALIKE_ON_ROLLOUTS * log_k:
        out.append(f"the posterior cannot tell the intentions apart even on the policy's own rollouts (loss "
                   f"{losses[-1]:.2f} of log K = {log_k:.2f}): the intentions behave alike")
    if losses and losses[-1] < SURE_ON_ROLLOUTS * log_k and h_demo > UNSURE_ON_DEMOS * log_k:
        out.append(f"the posterior tells the intentions apart on the policy's rollouts (loss {losses[-1]:.3f}) but "
                   f"not on the demos (mean entropy {h_demo:.2f} of log K = {log_k:.2f}): the intentions differ "
                   f"in ways the demos do not")
    if labels is None:
        mode = library.config.get("segment")
        by_episode = mode in ("episodes", "switches") and getattr(demos, "episode", None) is not None
        cost = float(library.config.get("switch_cost", 20.0)) if mode == "switches" else None
        labels = (library.segment(demos.obs, demos.actions, demos.episode, switch_cost=cost) if by_episode
                  else library.segment(demos.obs, demos.actions))
    share = np.bincount(np.asarray(labels, int), minlength=k)[:k] / max(1, len(labels))
    gone = merged_away(library)  # the E-step merged these into others on purpose (more intentions than skills)
    unused = [i for i in range(k) if share[i] < UNUSED_SHARE / k and i not in gone]
    if unused:
        out.append(f"intention(s) {unused} label {', '.join(f'{share[i]:.1%}' for i in unused)} of the demo pairs "
                   f"(a fair share is {1 / k:.0%}): the demos' skills are split over fewer intentions")
    _success_warnings(library, out)
    return out


def _success_warnings(library: Any, out: list[str]) -> None:
    """The warnings read off the run's own scores (its success matrix), appended to ``out``."""
    m = library.metrics or {}
    if m.get("success_matrix"):
        s = np.asarray(m["success_matrix"]) >= 0.5  # (intention, skill)
        several = {i: [n for n, hit in zip(m["skills"], row, strict=True) if hit] for i, row in enumerate(s)
                   if row.sum() >= 2}
        if several:
            out.append("intentions overlap: " + "; ".join(f"intention {i} succeeds at {names}"
                                                          for i, names in several.items())
                       + " (an option should do one skill)")
        uncovered = [n for n, hit in zip(m["skills"], s.any(0), strict=True) if not hit]
        shared = [n for n, c in zip(m["skills"], s.sum(0), strict=True) if c >= 2]
        rates = np.asarray(m["success_matrix"], float)
        if uncovered and shared:
            out.append(f"intentions overlap: several succeed at {shared}, none at {uncovered}")
        elif uncovered:
            out.append("a skill has no option: no intention succeeds at " + "; ".join(
                f"{n} in half its episodes (the best, intention {rates[:, j].argmax()}, in {rates[:, j].max():.0%})"
                for j, n in enumerate(m["skills"]) if n in uncovered) + " (more --steps, or another --seed)")
        served = m.get("per_skill_success_by_prior") or rates.max(0).tolist()
        weak = [(j, n) for j, n in enumerate(m["skills"])
                if n not in uncovered and served[j] < WEAK_SKILL]
        if weak:
            out.append("a skill is served weakly: " + "; ".join(
                f"{n} in {served[j]:.0%} of its episodes (intention {rates[:, j].argmax()})" for j, n in weak)
                + " (its option's demos may hold a second skill's too: let the E-step start from more intentions, "
                "e.g. --estep-clusters 3K; or more --steps)")
        mixed = []
        for i, row in enumerate(rates if rates.shape[1] >= 2 else []):
            second, first = np.argsort(row)[-2:]
            if i not in several and row[first] < 0.9 and row[second] >= MIXED_SECOND:
                mixed.append(f"intention {i}: {m['skills'][first]} in {row[first]:.0%} and {m['skills'][second]} "
                             f"in {row[second]:.0%} of its episodes")
        if mixed:
            out.append("an intention mixes skills: " + "; ".join(mixed) + " (its demos hold two skills; let the "
                       "E-step start from more intentions, e.g. --estep-clusters 3K: it merges those the demos do "
                       "not need)")

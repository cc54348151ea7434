"""The E-step: intentions inferred on the demonstrations, from their episode structure and no labels.

Where the state decides which skill applies (the gripper-pusher's block on the table or in the hand), an
intention drawn once per episode independently of the state carries no information about the skill in
the policy's own rollouts, so a posterior p(i|s,a) trained on them cannot label the demos by skill. The
demo file still says which pairs follow each other within one demo, and that is enough:

- **one intention per demo episode** (``switches=False``, demos that each hold one skill): k-means over a
  summary of each episode gives a first labelling; then hard EM: one small Gaussian BC policy per intention
  (its own network: the options compete for the episodes) is fitted to the pairs of its episodes, and every
  episode moves to the intention whose policy gives its actions the highest log-likelihood, until no episode
  moves. Hard EM keeps the groups it starts from where one policy can fit two skills (their episodes apart
  in state after the first steps), so the start matters. There are three k-means starts: the mean of the
  episode's standardised (s, a) pairs; the means of its three thirds side by side (its beginning, middle and
  end: two skills that share their way out but end apart have close means and distinct ends); and its
  travel, the mean of its last third minus the mean of its first (where it goes from where it began:
  neighbouring goals reached from one start can mix from either of the other two starts and stay apart
  from this one). Each start, and any restarts from random episode labellings, is refined and scored on
  held-out episodes: each intention's policy is fitted afresh on half of its episodes and scores the other
  half's actions; the best mean log-likelihood per pair wins
  (a start that groups the episodes as an earlier one did is refined once: on a few episodes, each its own
  group, the three starts coincide). In-sample the scores of a pure and a mixed labelling differ by less
  than the fits' own noise.
  Then, with ``merge_threshold`` > 0, intentions that are one skill split in two are merged: each
  intention's policy is fitted once on half of its episodes, two intentions are close when either one's
  policy explains the other's held-out episodes as well as the other's own (less than ``merge_threshold``
  nats lost per pair and action dimension), and groups of intentions join, the closest first, while every
  pair across the two groups is close (complete linkage). A join that costs half the threshold or more also
  needs the two groups apart from the rest: its cost at most 0.7 times the cheapest pair between either group
  and any third one (one skill's halves and two neighbouring skills can cost alike; what tells them apart
  is how far the rest is). Down to ``merge_floor`` groups (a run's ``--intentions``) that comparison alone
  decides, whatever the costs' scale: fewer demos per intention raise every cost, noisier demos lower them,
  and an absolute threshold kept one skill's halves apart in the first case and joined two skills in the
  second. Below ``merge_floor`` a join also needs its cost under the threshold, and the last two groups
  join only under half of it. A join that is not sure (half the threshold or more) also needs every pair
  across the two groups to overlap: one skill's episodes split in two run into each other, so some of either
  group's held-out episodes lose little (under ``MERGE_NEAR`` of the group's mean loss) under the other's
  policy; two skills, or two styles of one skill, leave a gap, every episode far better explained by its own
  (a share under ``MERGE_OVERLAP`` of either group's held-out episodes near the other: no join). An intention
  with under 4 episodes is not scored
  (a policy fitted on one episode explains even the same skill's next one poorly): it joins the group whose
  policies explain its episodes best. A merged group is never refitted and scored as
  one policy: a policy fitted on two skills' episodes explains a third one's more cheaply than either
  skill's own does, so merges scored that way chain one goal into the next. With more
  intentions than skills, the demos end up labelled with the effective number of intentions.
- **segments with switches** (``switches=True``, demos that chain skills in one trajectory): hard EM where
  the E-step is a Viterbi path per episode through the per-pair log-likelihoods with a sticky transition (a
  switch costs ``switch_cost`` nats). Each option is a linear policy fitted in closed form (so a fit is
  exact and two labellings compare on their merits, not on an optimiser's budget): least squares with a
  per-dimension Gaussian residual for continuous action dimensions, and logistic regression for a
  dimension that takes two values only (a gripper's open / close command). A Gaussian on such a dimension
  has no noise to fit, so whichever option holds one value throughout gets an unbounded likelihood there
  and the boundary goes where that command flips. The first labellings cut every demo into K consecutive
  parts (equal parts, then ``restarts`` random cut points shared by the demos); the path with the best
  Viterbi objective wins. An MLP option fits a whole chain alone, so the options would not compete.

Nothing here is given a demo's hidden skill label, start mode or success test: the trainer hands the E-step
the demos without their labels (tests/test_pure_imitation.py checks a run with them deleted or permuted).
"""

from __future__ import annotations

import numpy as np

from hirl.options.chain_estep import ChainEStep, LinearOptions
from hirl.options.estep import PICK_OUTLIERS, STARTS, EStep
from hirl.options.merge import MERGE_APART, MERGE_MIN_HALF, MERGE_NEAR, MERGE_OVERLAP, MERGE_SURE, complete_linkage
from hirl.options.segments import Segmentation, episode_bounds, groups_of_text, groups_text, viterbi

__all__ = ["MERGE_APART", "MERGE_MIN_HALF", "MERGE_NEAR", "MERGE_OVERLAP", "MERGE_SURE", "PICK_OUTLIERS", "STARTS",
           "ChainEStep", "EStep", "LinearOptions", "Segmentation", "complete_linkage", "episode_bounds",
           "groups_of_text", "groups_text", "infer_intentions", "viterbi"]


def infer_intentions(obs: np.ndarray, actions: np.ndarray, episode: np.ndarray, k: int, *, seed: int = 0,
                     switches: bool = False, **kwargs: float) -> Segmentation:
    """Label every demo pair with one of ``k`` intentions: one per demo episode (:class:`EStep`), or
    segments with switches inside each demo (:class:`ChainEStep`). No hidden label is read."""
    if switches:
        kwargs.pop("merge_threshold", None)
        kwargs.pop("merge_floor", None)
        # its linear options are least squares with a 1e-3 ridge, nearly blind to the inputs' scale (not measured)
        kwargs.pop("obs_std_floor", None)
        return ChainEStep(obs, actions, episode, k, seed=seed, **kwargs).run()  # type: ignore[arg-type]
    kwargs.pop("switch_cost", None)
    return EStep(obs, actions, episode, k, seed=seed, **kwargs).run()  # type: ignore[arg-type]

"""The E-step (hirl.options.segmentation), the state-dependent prior (hirl.options.prior) and the intention
wrapper that draws from it: labels found without labels, never read, and options that end where g says."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest
from sklearn.metrics import normalized_mutual_info_score as nmi

from hirl.demos import load_demos
from hirl.evaluate import boundary_error
from hirl.options.estep import _OptionBC, _OptionBCs, tanh
from hirl.options.intention import IntentionSpace, IntentionWrapper
from hirl.options.prior import IntentionPrior
from hirl.options.segmentation import (
    STARTS,
    EStep,
    LinearOptions,
    episode_bounds,
    infer_intentions,
    viterbi,
)


@pytest.fixture(scope="module")
def staged(demo_file_factory):
    """Point mass whose skills start apart (home -> goal 0, goal 0 -> goal 1): the state decides the skill."""
    return load_demos(demo_file_factory("pm_staged60.hdf5", "hirl/PointMass-v0", 60, env_kwargs={"start": "staged"}))


@pytest.fixture(scope="module")
def alike(demo_file_factory):
    """Point mass whose skills start alike (near the origin): the state at the start says nothing."""
    return load_demos(demo_file_factory("pm60.hdf5", "hirl/PointMass-v0", 60))


def test_episode_bounds():
    assert episode_bounds(np.array([0, 0, 1, 1, 1, 5])) == [(0, 2), (2, 5), (5, 6)]
    assert episode_bounds(np.array([], dtype=int)) == []


def test_viterbi_pays_for_switches():
    ll = np.zeros((10, 2))
    ll[:5, 0] = 1.0
    ll[5:, 1] = 1.0
    assert viterbi(ll, switch_cost=0.5).tolist() == [0] * 5 + [1] * 5  # a switch that pays 5 nats is taken
    assert len(set(viterbi(ll, switch_cost=6.0).tolist())) == 1  # one that costs more than it gains is not
    ll[7, 0] = 1.5  # one odd step does not split a segment when switching costs more than it gains
    assert viterbi(ll, switch_cost=2.0).tolist() == [0] * 5 + [1] * 5


@pytest.mark.parametrize("which", ["staged", "alike"])
def test_estep_finds_the_skills_without_their_labels(which, request):
    d = request.getfixturevalue(which)
    cheap = dict(seed=0, fit_steps=150, restarts=1, starts=("whole",))  # the subject is what is read, not the start
    seg = infer_intentions(d.obs, d.actions, d.episode, 2, **cheap)
    assert nmi(d.labels, seg.labels) > 0.95
    # one intention per demo episode
    for s, e in episode_bounds(d.episode):
        assert len(set(seg.labels[s:e].tolist())) == 1
    # that a run never reads the hidden labels is checked black-box in test_pure_imitation.py


def test_more_intentions_than_skills_merge_to_the_skills(alike):
    """K = 4 for 2 skills: the E-step splits each skill over two intentions, and the merge joins each pair back
    (each intention's policy explains its twin's held-out episodes as well as the twin's own); without the
    merge (threshold 0), all four intentions stay in use."""
    d = alike
    cheap = dict(seed=0, fit_steps=150, starts=("whole",))  # the subject is the merge, not the start
    seg = infer_intentions(d.obs, d.actions, d.episode, 4, merge_threshold=1.0, **cheap)
    used = np.unique(seg.labels)
    assert len(used) == 2 and nmi(d.labels, seg.labels) > 0.95
    assert {g[0] for g in seg.merged} <= set(used.tolist())  # each group merged into its first
    assert {i for g in seg.merged for i in g} | set(used.tolist()) == {0, 1, 2, 3}
    plain = infer_intentions(d.obs, d.actions, d.episode, 4, **cheap)
    assert len(np.unique(plain.labels)) == 4 and plain.merged == []


def _mirrored_episodes(n: int = 40, length: int = 30) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Two skills that mirror each other in time: out one way, back past the start, home (+, -, + and -, +, -).
    Over a whole episode both have the same mean state and action; their thirds differ."""
    rng = np.random.default_rng(0)
    obs, act, ep, lab = [], [], [], []
    t = np.arange(length)
    for i in range(n):
        sign = 1.0 if i % 2 == 0 else -1.0
        v = sign * np.where(t < length // 3, 3.0, np.where(t < 2 * length // 3, -6.0, 3.0)) / length
        x = np.concatenate([[0.0], np.cumsum(v)[:-1]])
        obs.append(np.stack([x, t / length, *rng.normal(size=(3, length))], 1))
        act.append(v[:, None] * length / 6 + 0.05 * rng.normal(size=(length, 1)))
        ep.append(np.full(length, i))
        lab.append(np.full(length, int(sign < 0)))
    return np.concatenate(obs), np.concatenate(act), np.concatenate(ep), np.concatenate(lab)


def test_the_kmeans_start_over_thirds_tells_apart_skills_with_the_same_mean():
    obs, act, ep, lab = _mirrored_episodes()
    es = EStep(obs, act, ep, 2, seed=0)
    assert nmi(lab, es.kmeans_labels("whole")) < 0.2  # the whole-episode means are alike: k-means splits the noise
    assert nmi(lab, es.kmeans_labels("thirds")) == 1.0
    assert es.starts == STARTS == ("whole", "thirds", "travel")  # the default: every start
    with pytest.raises(ValueError, match="starts must be one or more of whole, thirds, travel"):
        EStep(obs, act, ep, 2, starts=("halves",))
    with pytest.raises(ValueError, match="start must be one of"):
        es.kmeans_labels("halves")


def test_the_kmeans_start_over_the_travel_tells_apart_skills_that_start_anywhere():
    """Two skills that go opposite ways (x rises or falls by 3) from starts spread wider than that (x0 ~ N(0, 5)),
    with the same actions: the means of the whole episode and of its thirds are ruled by where it starts, the
    last third minus the first by where it goes."""
    rng = np.random.default_rng(0)
    obs, act, ep, lab = [], [], [], []
    t = np.arange(30) / 30
    for i in range(40):
        sign = 1.0 if i % 2 == 0 else -1.0
        obs.append(np.stack([rng.normal(0, 5) + sign * 3 * t, t], 1))
        act.append(np.cos(2 * np.pi * t)[:, None])
        ep.append(np.full(30, i))
        lab.append(np.full(30, int(sign < 0)))
    obs, act, ep, lab = map(np.concatenate, (obs, act, ep, lab))
    es = EStep(obs, act, ep, 2, seed=0)
    assert nmi(lab, es.kmeans_labels("whole")) < 0.3 and nmi(lab, es.kmeans_labels("thirds")) < 0.3
    assert nmi(lab, es.kmeans_labels("travel")) == 1.0


def test_each_start_is_scored_and_one_that_loses_changes_nothing_that_follows(monkeypatch):
    """The E-step refines every start and keeps the best-scoring labels; when the first start wins, the
    result and the random state the merge goes on from are those of the first start alone."""
    obs, act, ep, _ = _mirrored_episodes()
    kw = dict(seed=0, fit_steps=60, merge_threshold=1.0)
    alone = EStep(obs, act, ep, 4, starts=("whole",), **kw)
    seg_alone = alone.run()
    every = EStep(obs, act, ep, 4, **kw)
    real_score = EStep.score
    calls: list[float] = []

    def first_wins(self, labels):
        calls.append(real_score(self, labels))
        return calls[-1] - 1e6 * (len(calls) - 1)  # every later start scores lower

    monkeypatch.setattr(EStep, "score", first_wins)
    seg_every = every.run()
    assert len(seg_every.restart_scores) == 3 and len(calls) == 3
    np.testing.assert_array_equal(seg_every.labels, seg_alone.labels)
    assert seg_every.merged == seg_alone.merged
    assert every.rng.bit_generator.state == alone.rng.bit_generator.state
    order = iter([0.0, 1.0, 0.5])  # the second start scored highest: its labelling is kept
    monkeypatch.setattr(EStep, "score", lambda self, labels: next(order))
    seg = EStep(obs, act, ep, 2, seed=0, fit_steps=60, restarts=1).run()  # (at K = 2 the travel start groups
    assert seg.restart_scores == [0.0, 1.0, 1.0, 0.5] and seg.log_likelihood == 1.0  # as the thirds one does)


def test_a_start_that_groups_the_episodes_as_an_earlier_one_is_refined_once(monkeypatch):
    """Four episodes at K = 4: every k-means start puts each episode in its own group, so the E-step refines
    and scores that partition once and repeats its score for the other two starts. Where the starts differ,
    each is refined."""
    obs, act, ep, _ = _mirrored_episodes(n=4)
    e = EStep(obs, act, ep, 4, seed=0, fit_steps=20)
    assert e.partition(np.repeat([3, 1, 3, 0], 30)) == e.partition(np.repeat([0, 2, 0, 1], 30)) == (0, 1, 0, 2)
    assert e.partition(np.repeat([0, 1, 1, 2], 30)) != (0, 1, 0, 2)
    real_refine = EStep.refine
    refined: list[tuple[int, ...]] = []

    def counted(self, labels):
        refined.append(self.partition(labels))
        return real_refine(self, labels)

    monkeypatch.setattr(EStep, "refine", counted)
    seg = e.run()
    assert refined == [(0, 1, 2, 3)] and len(set(seg.restart_scores)) == 1 and len(seg.restart_scores) == 3
    refined.clear()
    obs, act, ep, _ = _mirrored_episodes(n=12)
    EStep(obs, act, ep, 2, seed=0, fit_steps=20, starts=("whole", "thirds")).run()
    assert len(refined) == 2 and refined[0] != refined[1]  # the mirrored skills: the whole start mixes them


def test_merging_joins_groups_only_where_every_pair_across_them_is_close():
    """Complete linkage: a chain of close pairs (0-1, 1-2, 2-3) with far ends does not join into one group, as
    a merged group scored by one policy fitted on all of it did (Reacher-5 and -6: one target after another);
    groups join the closest first, and nothing joins at or over the threshold."""
    from hirl.options.segmentation import complete_linkage

    costs = {(0, 1): 0.1, (1, 2): 0.2, (2, 3): 0.3, (0, 2): 1.5, (1, 3): 1.5, (0, 3): 3.0,
             (0, 4): 2.0, (1, 4): 2.0, (2, 4): 2.0, (3, 4): 2.0}
    assert complete_linkage(costs, [0, 1, 2, 3, 4], 1.0) == [[0, 1], [2, 3], [4]]
    assert complete_linkage(costs, [4, 3, 2, 1, 0], 1.0) == [[0, 1], [2, 3], [4]]
    near = {(0, 1): 0.5, (1, 2): 0.4, (0, 2): 0.9}
    assert complete_linkage(near, [0, 1, 2], 0.8) == [[0], [1, 2]]  # the closest pair first, not 0+1
    assert complete_linkage(near, [0, 1, 2], 1.0) == [[0, 1, 2]]  # then 0 joins: its farthest pair is 0.9
    assert complete_linkage(costs, [0, 1, 2, 3, 4], 0.1) == [[0], [1], [2], [3], [4]]
    assert complete_linkage(costs, [0, 1, 2, 3, 4], 10.0) == [[0, 1, 2, 3, 4]]
    assert complete_linkage({}, [7], 1.0) == [[7]]


def test_a_costly_join_needs_its_groups_apart_from_the_rest():
    """Over ``sure``, two groups join only where the pair is closer than ``apart`` times anything else near either:
    two neighbouring targets (Reacher-6 seed 1: 0.91 between them, 1.01 to the next target) stay apart, while
    a target's two halves at 0.90 join where the other target is 3 or more away (Reacher-2 seed 2), and so do
    pairs under ``sure`` whatever their neighbours (one target's twins at ~0)."""
    from hirl.options.segmentation import complete_linkage

    def sym(pairs: dict[tuple[int, int], float], n: int, far: float = 3.0) -> dict[tuple[int, int], float]:
        return {(i, j): pairs.get((i, j), far) for i in range(n) for j in range(i + 1, n)}

    neighbours = sym({(0, 1): 0.02, (2, 3): 0.01, (0, 2): 0.91, (0, 3): 0.88, (1, 2): 0.9, (1, 3): 0.85,
                      (2, 4): 1.01}, 5)
    assert complete_linkage(neighbours, range(5), 1.0) == [[0, 1, 2, 3], [4]]  # one threshold joins the targets
    assert complete_linkage(neighbours, range(5), 0.5, apart=0.7) == [[0, 1], [2, 3], [4]]
    halves = sym({(0, 2): 0.90, (1, 3): 0.17}, 4)
    assert complete_linkage(halves, range(4), 0.5, apart=0.7, floor=2) == [[0, 2], [1, 3]]
    assert complete_linkage(halves, range(4), 0.5, apart=0.2, floor=2) == [[0], [1, 3], [2]]
    assert complete_linkage({(0, 1): 0.9}, [0, 1], 0.5, apart=0.1) == [[0, 1]]  # no third, 1 asked for
    assert complete_linkage({(0, 1): 0.9}, [0, 1], 0.5, apart=0.1, floor=2) == [[0], [1]]  # 2 asked for


# the merge's costs as the E-step measured them on the robustness table's Reacher demos (seed 0, from 2N
# intentions; benchmarks/estep_purity.py), and which target holds each group's episodes
_HALF_R2 = {(0, 1): 4.52, (0, 2): 2.79, (0, 3): 0.35, (1, 2): 1.83, (1, 3): 3.07, (2, 3): 4.75}  # targets 0 1 1 0
_ROUGH_R2 = {(0, 1): 0.85, (0, 2): 0.09, (0, 3): 0.93, (1, 2): 0.44, (1, 3): 0.34, (2, 3): 0.43}  # 0 1 0 1
_STYLES_R3 = {(0, 1): 4.54, (0, 2): 1.8, (0, 3): 0.15, (0, 4): 3.28, (0, 5): 3.44, (1, 2): 4.53, (1, 3): 3.74,
              (1, 4): 2.69, (1, 5): 0.12, (2, 3): 2.04, (2, 4): 4.3, (2, 5): 2.91, (3, 4): 2.88, (3, 5): 2.93,
              (4, 5): 2.14}  # targets 2 0 1 2 1 0, target 1's two ways round the arm in groups 2 and 4


def test_the_merge_goes_down_to_the_intentions_asked_for_by_how_the_costs_compare_not_their_scale():
    """Down to --intentions groups a join passes by the neighbour rule alone: half of Reacher-2's demos leave
    one target's two groups 1.83 apart (over the threshold of 1, fewer episodes per policy) with the other
    target 2.79 or more away, and they join (by the threshold alone, three groups stayed: NMI 0.80).
    Below --intentions the threshold holds too, and the last two groups join only under the sure share: rough
    Reacher-2's targets cost 0.43-0.93 apart, all under the threshold, and stay two (they became one). Where
    the demos hold more behaviours than asked for (Reacher-3's target reached two ways round, 4.3 apart),
    the join of two targets at 1.8 is refused, as before."""
    from hirl.options.segmentation import MERGE_APART, MERGE_SURE, complete_linkage

    def merge(costs: dict[tuple[int, int], float], floor: int) -> list[list[int]]:
        return complete_linkage(costs, range(max(j for _, j in costs) + 1), MERGE_SURE, apart=MERGE_APART,
                                floor=floor)

    assert merge(_HALF_R2, 2) == [[0, 3], [1, 2]]
    assert merge(_ROUGH_R2, 2) == [[0, 2], [1, 3]]
    assert merge(_STYLES_R3, 3) == [[0, 3], [1, 5], [2], [4]]
    assert merge(_HALF_R2, 10) == [[0, 3], [1], [2]]  # the threshold at every join: three groups


# the same seen with all of Reacher-3's demos at seed 2: target 2's groups 1 and 5, target 0's 0 and 2, target 1's
# two ways round in 3 and 4; with each pair's overlap (merge_overlaps) as the E-step measured it
_STYLES_R3_SEED2 = {(0, 1): 3.96, (0, 2): 0.18, (0, 3): 4.93, (0, 4): 3.76, (0, 5): 3.27, (1, 2): 3.3, (1, 3): 1.4,
                    (1, 4): 2.84, (1, 5): 0.01, (2, 3): 2.93, (2, 4): 1.94, (2, 5): 2.85, (3, 4): 5.16, (3, 5): 1.36,
                    (4, 5): 2.68}  # targets 0 2 0 1 1 2
_STYLES_R3_SEED2_OVERLAP = {(0, 1): 0.0, (0, 2): 0.26, (0, 3): 0.0, (0, 4): 0.0, (0, 5): 0.0, (1, 2): 0.0,
                            (1, 3): 0.03, (1, 4): 0.0, (1, 5): 0.35, (2, 3): 0.0, (2, 4): 0.04, (2, 5): 0.0,
                            (3, 4): 0.0, (3, 5): 0.06, (4, 5): 0.0}
_HALF_R2_OVERLAP = {(0, 1): 0.0, (0, 2): 0.0, (0, 3): 0.46, (1, 2): 0.33, (1, 3): 0.0, (2, 3): 0.0}


def test_a_join_that_is_not_sure_needs_the_two_groups_to_overlap():
    """The neighbour rule alone joins Reacher-3's target 2 with one of target 1's two styles (1.4 apart, the
    rest 2.68 or more away: the floor of 3 groups asks for one more join); every one of those episodes is far
    better explained by its own group's policy (overlap 0.03-0.06), so with the overlap test they stay apart
    and the target keeps its two styles. Half of Reacher-2's demos, one target's two groups 1.83 apart,
    overlap by 0.33 and still join."""
    from hirl.options.segmentation import MERGE_APART, MERGE_SURE, complete_linkage

    def merge(costs, overlap, floor):
        return complete_linkage(costs, range(max(j for _, j in costs) + 1), MERGE_SURE, apart=MERGE_APART,
                                floor=floor, overlap=overlap)

    assert merge(_STYLES_R3_SEED2, None, 3) == [[0, 2], [1, 3, 5], [4]]  # without it: two targets in one group
    assert merge(_STYLES_R3_SEED2, _STYLES_R3_SEED2_OVERLAP, 3) == [[0, 2], [1, 5], [3], [4]]
    assert merge(_HALF_R2, _HALF_R2_OVERLAP, 2) == [[0, 3], [1, 2]]


def test_overlaps_tell_one_skill_split_in_two_from_two_skills():
    """merge_overlaps on constructed log-likelihoods: two groups whose held-out episodes run into each other
    (some explained as well by either policy) overlap; two whose every episode is far better explained by its
    own do not."""
    from hirl.options.merge import merge_overlaps

    bounds = [(10 * i, 10 * i + 10) for i in range(8)]
    labels = np.repeat([0, 0, 0, 0, 1, 1, 1, 1], 10)
    held = np.repeat([False, True] * 4, 10)
    own = np.repeat([0.0] * 4 + [-2.0] * 4, 10)  # group 0's policy: its own episodes well, group 1's badly
    apart = {0: own, 1: own[::-1]}  # every held-out episode 2 nats per pair better under its own policy
    assert merge_overlaps(labels, held, apart, bounds)[(0, 1)] == 0.0
    near = own[::-1].copy()
    near[30:40] = -0.05  # group 0's second held-out episode explained nearly as well by group 1's policy
    assert merge_overlaps(labels, held, {0: own, 1: near}, bounds)[(0, 1)] == 0.5


def test_the_esteps_tanh_is_torchs_in_value_and_gradient():
    """The E-step's policies use tanh as 2 sigmoid(2x) - 1 (a vectorised kernel): the same values and gradients
    as torch.tanh to float32's rounding, from saturation to 0."""
    import torch

    x = torch.cat([torch.linspace(-30, 30, 2001), torch.tensor([0.0, 1e-8, -1e-8, 1e-4])]).requires_grad_()
    ref = x.detach().clone().requires_grad_()
    y, y_ref = tanh(x), torch.tanh(ref)
    torch.testing.assert_close(y, y_ref, rtol=0, atol=1e-6)
    g = torch.randn_like(y)
    y.backward(g)
    y_ref.backward(g)
    assert x.grad is not None and ref.grad is not None
    torch.testing.assert_close(x.grad, ref.grad, rtol=0, atol=1e-5)


def test_models_fitted_together_get_the_steps_each_would_get_alone(alike):
    """The E-step fits its intentions' BC policies in one batched step; each ends where it would alone (same
    minibatches, its own loss), a model without pairs is left untouched, and unequal minibatches (a model
    with fewer pairs than a batch) are each averaged over their own rows."""
    import torch

    d = alike
    est = EStep(d.obs, d.actions, d.episode, 3, seed=0, fit_steps=20)
    idx = [np.arange(0, 400), np.array([], np.int64), np.arange(500, 600)]  # 100 < the batch of 256
    torch.manual_seed(0)
    base = [_OptionBC(est.x.shape[1], est.a.shape[1], est.hidden) for _ in idx]
    together = _OptionBCs(base)
    alone = [_OptionBCs([m]) for m in base]
    before = {k: v.clone() for k, v in together.state_dict().items()}
    est._fit_many(together, est._optimizer(together), idx)
    est.rng = np.random.default_rng(np.random.SeedSequence([0, 0xE57]))  # the draws again, one model at a time
    for m, ix in zip(alone, idx, strict=True):
        est._fit_many(m, est._optimizer(m), [ix])
    for j, a in enumerate(alone):
        for k, x in a.state_dict().items():
            torch.testing.assert_close(x[0], together.state_dict()[k][j], rtol=1e-4, atol=1e-5, msg=k)
    for k, v in together.state_dict().items():
        assert torch.equal(v[1], before[k][1]), k
    assert not torch.equal(together.log_std[0], before["log_std"][0])


def test_a_runs_estep_sets_its_intentions_and_is_read_back_on_resume(alike, tmp_path, monkeypatch):
    """label_episodes: the E-step over 2 K (K = 2 here), merged, renumbered 0..K'-1, so the policy gets one
    intention per behaviour; kept in --out and read back (not rerun) while the settings and demos match."""
    from hirl.config import DiscoverSettings
    from hirl.options import structure

    s = DiscoverSettings(intentions=2, seed=0)
    assert s.estep_k == 4 and dataclasses.replace(s, estep_clusters=2).estep_k == 2
    assert dataclasses.replace(s, prior="uniform").estep_k == 2  # no E-step over the episodes: K
    seg = structure.label_episodes(s, alike, tmp_path)
    assert sorted(np.unique(seg.labels).tolist()) == [0, 1] and nmi(alike.labels, seg.labels) > 0.95
    assert len(seg.merged) == 2 and (tmp_path / structure.ESTEP_FILE).exists()

    def no_rerun(*a, **k):
        raise AssertionError("the E-step ran again")

    monkeypatch.setattr("hirl.options.segmentation.infer_intentions", no_rerun)
    again = structure.label_episodes(s, alike, tmp_path)
    np.testing.assert_array_equal(again.labels, seg.labels)
    assert again.merged == seg.merged and again.log_likelihood == seg.log_likelihood
    with pytest.raises(AssertionError, match="ran again"):  # other settings: not the cached labelling
        structure.label_episodes(dataclasses.replace(s, merge_threshold=0.5), alike, tmp_path)
    with pytest.raises(AssertionError, match="ran again"):
        structure.label_episodes(dataclasses.replace(s, obs_std_floor=1.0), alike, tmp_path)


def test_a_runs_obs_std_floor_reaches_its_estep(alike, monkeypatch):
    """--obs-std-floor is the E-step's too: label_episodes builds its EStep with the run's floor."""
    from hirl.config import DiscoverSettings
    from hirl.options import segmentation, structure

    seen: list[float] = []

    class Recording(EStep):
        def __init__(self, *a, **k):
            seen.append(k.get("obs_std_floor", 0.0))
            super().__init__(*a, **{**k, "fit_steps": 20, "max_iterations": 1, "starts": ("whole",)})

    monkeypatch.setattr(segmentation, "EStep", Recording)
    structure.label_episodes(DiscoverSettings(intentions=2, seed=0, obs_std_floor=0.7), alike)
    assert seen == [0.7]


def _jittered_episodes(n: int = 40, length: int = 30) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Two skills told apart by one state dimension's level (+1 or -1, under noise of std 1), beside four noise
    dimensions, the time, and three dimensions that are constant through an episode and vary a little from one
    to the next (std 0.01, as a target's position does): standardised to unit variance, those three are larger
    than the skill's."""
    rng = np.random.default_rng(0)
    obs, act, ep, lab = [], [], [], []
    t = np.arange(length) / length
    for i in range(n):
        sign = 1.0 if i % 2 == 0 else -1.0
        jitter = np.repeat(0.01 * rng.normal(size=(1, 3)), length, 0)
        obs.append(np.column_stack([sign + rng.normal(size=length), t, rng.normal(size=(length, 4)), jitter]))
        act.append(0.1 * rng.normal(size=(length, 1)))
        ep.append(np.full(length, i))
        lab.append(np.full(length, int(sign < 0)))
    o, a, e, y = (np.concatenate(p) for p in (obs, act, ep, lab))
    return o, a, e, y


def test_obs_std_floor_keeps_the_kmeans_start_off_dimensions_that_only_tell_episodes_apart():
    """Unfloored, k-means over the episodes' standardised summaries splits them by the three jitter dimensions;
    with --obs-std-floor 1 those are scaled like the median dimension, and the start finds the skills. The BC
    policies' inputs are floored alike."""
    obs, act, ep, lab = _jittered_episodes()
    plain, floored = EStep(obs, act, ep, 2, seed=0), EStep(obs, act, ep, 2, seed=0, obs_std_floor=1.0)
    assert nmi(lab, plain.kmeans_labels("whole")) < 0.2
    assert nmi(lab, floored.kmeans_labels("whole")) == 1.0
    assert float(plain.x[:, 6:].std(0).min()) > 0.8  # unit variance, less the 1e-3 added to each std
    np.testing.assert_allclose(floored.x[:, 6:].std(0).numpy(), obs[:, 6:].std(0) / np.sort(obs.std(0))[4],
                               rtol=1e-3)  # torch.std is over n - 1


@pytest.mark.parametrize("env_id, env_kwargs, episodes", [
    ("hirl/PointMass-v0", {"start": "staged"}, 40),  # home -> goal 0 -> goal 1
    ("hirl/GripperPusher-v0", {"carry_height": [0.01, 0.11], "carry_steps": 30}, 24),  # grasp, then push
])
def test_chain_estep_finds_where_each_demo_switches(env_id, env_kwargs, episodes, demo_file_factory):
    """Full-task demos, the switch recorded only in the hidden labels: the Viterbi E-step over closed-form
    linear options puts it where the experts switched. On the gripper-pusher it fails if the gripper's
    open/close command is modelled as Gaussian (the boundary then goes where the hand closes, 13 steps
    early) or if only the equal-parts start is tried."""
    d = load_demos(demo_file_factory(f"chain_{env_id.split('/')[1]}.hdf5", env_id, episodes, env_kwargs=env_kwargs,
                                     chain=True))
    seg = infer_intentions(d.obs, d.actions, d.episode, 2, seed=0, switches=True)
    assert nmi(d.labels, seg.labels) >= 0.9, nmi(d.labels, seg.labels)
    assert boundary_error(seg.labels, d.labels, d.episode) <= 1.0
    assert len(seg.restart_scores) == 13  # the equal parts and 12 stratified random cuts
    # the hidden labels are never read (they are not an argument); another seed draws other cuts, same answer
    again = infer_intentions(d.obs, d.actions, d.episode, 2, seed=1, switches=True)
    assert nmi(seg.labels, again.labels) >= 0.9


def test_linear_options_model_a_two_valued_dimension_as_logistic():
    rng = np.random.default_rng(0)
    obs = rng.standard_normal((400, 3))
    grip = np.where(obs[:, 0] > 0, 1.0, -1.0)  # a command that flips with the state
    actions = np.stack([obs[:, 1] + 0.05 * rng.standard_normal(400), np.full(400, 0.3), grip], 1)
    opts = LinearOptions(obs, actions)
    assert opts.binary_dims == [2] and opts.continuous_dims == [0]  # the constant dimension says nothing
    fit = opts.fit(np.arange(400))
    ll = opts.log_likelihood(fit)
    assert np.isfinite(ll).all() and ll.mean() > 0.5  # the Gaussian part is sharp, the logistic part right
    held = opts.fit(np.flatnonzero(grip > 0))  # one value throughout: a bounded rate, not an infinite density
    assert np.isfinite(opts.log_likelihood(held)).all()
    assert opts.log_likelihood(held)[grip > 0].mean() > opts.log_likelihood(held)[grip < 0].mean() + 3


def test_prior_is_sharp_where_the_state_decides_and_uniform_where_it_does_not(staged, alike):
    for d, sharp in ((staged, True), (alike, False)):
        g = IntentionPrior(d.obs.shape[1], 2)
        st = g.fit(d.obs, d.labels, d.episode, seed=0)
        if sharp:
            assert st["prior/heldout_accuracy"] > 0.97 and st["prior/start_entropy"] < 0.15, st
        else:  # which goal a demo heads for is not in its first state
            assert st["prior/start_entropy"] > 0.8 * np.log(2), st
        # numpy copy used by the rollout envs: the same function
        np.testing.assert_allclose(g.numpy_fn()(d.obs[:50]), g.probs(d.obs[:50]), atol=1e-5)


@pytest.mark.parametrize("size", [256, 7])
def test_the_priors_minibatches_are_those_drawn_one_call_per_step(size):
    """g's fit draws its minibatches at once where that is the random stream of one call per step."""
    pool = np.arange(3, 300)
    one, many = np.random.default_rng(5), np.random.default_rng(5)
    at_once = IntentionPrior._draws(one, pool, 40, size)
    np.testing.assert_array_equal(at_once, np.stack([many.choice(pool, size=size) for _ in range(40)]))
    assert one.integers(1 << 30) == many.integers(1 << 30)  # and leaves the stream where the calls leave it


def test_wrapper_draws_from_the_prior_and_ends_options_where_it_says():
    space = IntentionSpace(num_intentions=2)
    env = gym.make("hirl/PointMass-v0")

    def prior(obs):  # intention 0 on the left half-plane, 1 on the right
        return np.array([1.0, 0.0]) if obs[0] < 0 else np.array([0.0, 1.0])

    w = IntentionWrapper(env, space, prior=prior, termination=0.1)
    obs, _ = w.reset(seed=2)  # starts left of x = 0
    first = w.intention
    assert first == (0 if obs[0] < 0 else 1)
    switched = 0
    for _ in range(30):  # push right: the option of the left half ends when the mass crosses x = 0
        obs, _, _, _, info = w.step(np.array([1.0, 0.0], np.float32))
        switched += bool(info.get("intention_switched"))
        assert obs[-2:].tolist() == space.encode(w.intention).tolist()
    assert first == 0 and w.intention == 1 and switched == 1
    w.reset(seed=1, options={"intention": 0})  # a fixed intention runs to the end
    for _ in range(30):
        w.step(np.array([1.0, 0.0], np.float32))
    assert w.intention == 0
    with pytest.raises(ValueError, match="categorical"):
        IntentionWrapper(env, IntentionSpace(num_intentions=0, continuous_dim=1), prior=prior)


def test_explore_episodes_keep_a_uniform_intention_and_are_flagged():
    """--explore: such an episode's intention is drawn uniformly and kept (no termination), every step says
    off_prior (D's term is off there); the others follow g."""
    space = IntentionSpace(num_intentions=2)
    w = IntentionWrapper(gym.make("hirl/PointMass-v0"), space, prior=lambda obs: np.array([1.0, 0.0]),
                         termination=0.5, explore=0.5)
    seen = {True: set(), False: set()}
    for ep in range(20):
        w.reset(seed=ep)
        first = w.intention
        flags = {bool(w.step(np.zeros(2, np.float32))[4].get("off_prior")) for _ in range(5)}
        assert len(flags) == 1
        off = flags.pop()
        seen[off].add(first)
        assert w.intention == first  # kept: an explore episode never ends its option, g always picks 0
    assert seen[False] == {0} and seen[True] == {0, 1}


def test_gmm_segments_finds_state_separated_skills():
    """Two skills in different regions of state space with different action laws: the mixture labels
    them apart (up to a permutation), with no labels given."""
    from sklearn.metrics import normalized_mutual_info_score

    from hirl.options.warmstart import gmm_segments

    rng = np.random.default_rng(0)
    s0, s1 = rng.normal([0, 0], 0.3, (300, 2)), rng.normal([2, 1], 0.3, (200, 2))
    a0, a1 = -s0 + 0.05 * rng.standard_normal(s0.shape), 0.5 * s1[:, ::-1] + 0.05 * rng.standard_normal(s1.shape)
    obs, act = np.concatenate([s0, s1]).astype(np.float32), np.concatenate([a0, a1]).astype(np.float32)
    truth = np.r_[np.zeros(300), np.ones(200)]
    labels = gmm_segments(obs, act, 2, seed=0)
    assert set(labels) == {0, 1}
    assert normalized_mutual_info_score(truth, labels) > 0.95


@pytest.mark.parametrize("start", ["whole", "thirds", "travel"])
def test_episodes_of_one_pair_are_summarised_by_their_own_pair(start):
    """A demo file of one-step episodes: each episode's thirds are its one pair (never the next episode's, nor
    an empty slice's NaN, which k-means refuses)."""
    from hirl.options.segmentation import EStep

    rng = np.random.default_rng(0)
    side = np.repeat([-1.0, 1.0], 6)
    obs = (side[:, None] + 0.01 * rng.standard_normal((12, 2))).astype(np.float32)
    est = EStep(obs, obs.copy(), np.arange(12), 2, seed=0, starts=(start,))
    labels = est.kmeans_labels(start)
    if start == "travel":  # one pair travels nowhere: every episode's summary is 0
        assert set(labels.tolist()) <= {0, 1}
    else:
        assert nmi(side, labels) == 1.0


def test_the_starts_partition_and_held_halves_of_a_labelling():
    """The E-step's pieces alone: a labelling spread over episodes, the partition it makes whatever the
    intentions' numbers, and every other episode of each intention held out."""
    from hirl.options.estep_score import held_half
    from hirl.options.estep_starts import partition, spread

    bounds = [(0, 2), (2, 5), (5, 6), (6, 9)]
    labels = spread(np.array([3, 1, 3, 3]), bounds, 9)
    assert labels.tolist() == [3, 3, 1, 1, 1, 3, 3, 3, 3]
    assert partition(labels, bounds) == partition(spread(np.array([0, 2, 0, 0]), bounds, 9), bounds) == (0, 1, 0, 0)
    assert partition(spread(np.array([0, 0, 1, 1]), bounds, 9), bounds) == (0, 0, 1, 1)
    assert held_half(labels, bounds).tolist() == [False] * 5 + [True] + [False] * 3  # intention 3's 2nd episode


def _linear_skills(n: int = 40, length: int = 20) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Two skills over the same states: the action follows the first state dimension (skill 0) or its negative
    (skill 1); episodes alternate between them."""
    rng = np.random.default_rng(3)
    obs = rng.normal(size=(n * length, 3))
    skill = np.repeat(np.arange(n) % 2, length)
    act = np.where(skill == 0, 1.0, -1.0)[:, None] * obs[:, :1] + 0.1 * rng.normal(size=(n * length, 1))
    return obs, act, np.repeat(np.arange(n), length), skill


WRONG = [1, 5, 9, 13]
"""Four of :func:`_linear_skills`' skill-1 episodes, labelled with skill 0 by :func:`_mislabelled`."""


def _mislabelled(skill: np.ndarray, ep: np.ndarray) -> np.ndarray:
    labels = skill.copy()
    labels[np.isin(ep, WRONG)] = 0
    return labels


def test_the_episodes_a_label_puts_in_the_wrong_group_are_in_doubt():
    """--doubtful's pick: every episode scored by the policies fitted on the half of each group it is not in; the
    episodes of skill 1 labelled with skill 0's group are the ones in doubt, each best explained by skill 1's
    group, and the rest are not in doubt."""
    obs, act, ep, skill = _linear_skills()
    e = EStep(obs, act, ep, 2, seed=0)
    assert e.doubtful_episodes(_mislabelled(skill, ep)) == dict.fromkeys(WRONG, 1)
    assert e.doubtful_episodes(skill) == {}  # the true labelling: nothing in doubt


@pytest.mark.parametrize("mode", ["skip", "relabel"])
def test_a_runs_labels_of_the_episodes_in_doubt_are_kept_for_skip_and_moved_for_relabel(mode, monkeypatch):
    """label_episodes with --doubtful: the E-step's labelling with four of skill 1's episodes in skill 0's group;
    skip keeps the labels and names the four, relabel gives them skill 1's group's label."""
    from hirl.config import DiscoverSettings
    from hirl.demos import DemoSet
    from hirl.options import structure
    from hirl.options.segmentation import Segmentation

    obs, act, ep, skill = _linear_skills()
    labels = _mislabelled(skill, ep)
    demos = DemoSet(obs=obs.astype(np.float32), actions=act.astype(np.float32), labels=np.full(len(ep), -1),
                    episode=ep, skill_names=("a", "b"), env_id="none")
    monkeypatch.setattr("hirl.options.segmentation.infer_intentions",
                        lambda *a, **k: Segmentation(labels=labels, log_likelihood=0.0, iterations=1))
    seg = structure.label_episodes(DiscoverSettings(intentions=2, doubtful=mode), demos)
    assert seg.doubtful == WRONG
    np.testing.assert_array_equal(seg.labels, labels if mode == "skip" else skill)


def test_the_bc_draws_skip_the_pairs_of_the_episodes_in_doubt(alike, tmp_path):
    """The structure a run trains with leaves the doubtful episodes' pairs out of the rows the BC warm start and
    term draw from, and keeps their labels for the posterior and g(i|s)."""
    from discover_configs import default_config

    from hirl.options.intention import IntentionSpace
    from hirl.options.segmentation import Segmentation
    from hirl.options.structure import DemoStructure

    labels = alike.labels.copy()
    bounds = episode_bounds(alike.episode)
    seg = Segmentation(labels=labels, log_likelihood=0.0, iterations=1, doubtful=[2, 7])
    st = DemoStructure(default_config(tmp_path, "demos.hdf5", doubtful="skip"), alike.unlabelled(),
                       IntentionSpace(num_intentions=2), alike.obs.shape[1], seg)
    st.infer()
    out = np.concatenate([np.arange(*bounds[i]) for i in (2, 7)])
    rows = st.bc_rows.numpy()
    assert len(rows) == len(labels) - len(out) and not np.isin(out, rows).any()
    np.testing.assert_array_equal(st.labels, labels)
    assert st.stats["estep/doubtful_episodes"] == 2 and st.doubtful == [2, 7]


@pytest.mark.heavy
def test_obs_std_floor_labels_few_reacher_demos_by_their_targets(demo_file_factory):
    """Reacher-5, 12 demos per target: each target's position varies a little from episode to episode, and 10 of
    the 30 state dimensions hold those positions. Standardised to unit variance they mislead the E-step (NMI
    0.62 at seed 0 without the floor: the regression this guards against); floored at the median std, its
    labelling follows the targets (0.78)."""
    d = load_demos(demo_file_factory("reacher5_60.hdf5", "hirl/MultiReacher-v0", 60, {"num_targets": 5}))
    seg = infer_intentions(d.obs, d.actions, d.episode, 10, seed=0, merge_threshold=1.0, merge_floor=5,
                           obs_std_floor=1.0)
    assert nmi(d.labels, seg.labels) > 0.72

"""Scoring a discovered option library against the hidden skills (labels are used here only).

- Generation: roll out pi(.|., i) for every intention (every category, or a grid over [-1, 1]) on the
  same seeded episodes (each skill scored on its own start where skills start differently, e.g. the
  gripper-pusher's grasp from the table and push from the block in hand); classify each rollout by
  which skill's success test holds at its end; build the intention x skill success matrix; match
  intentions to skills (Hungarian, maximising success; ties broken by normalised return).
  **coverage** = skills whose matched intention succeeds in at least half its episodes / skills;
  **per-skill success** = success rate of the matched intention; **normalized return** =
  (R - R_random) / (R_expert - R_random) of the matched intention, and its **minimum** over skills;
  where a skill is done by several intentions (one per style of its demos) and the library has a prior
  g(i|s), **per-skill success, g's pick** = the success of the intention g(i|s_0) prefers at each episode's
  start among those whose best skill it is (the matched one and any other that succeeds at it more than at
  any other skill): the skill as the library serves it when the state chooses the style;
  **generation NMI** between intention and outcome over all rollouts; **behaviour NMI** the same with
  each rollout labelled by the skill it scores the highest normalised return on, pass or fail.
- Segmentation: argmax p(i|s,a) on the demonstration pairs vs their hidden labels: NMI and
  Hungarian-matched accuracy (continuous intentions: k-means of the posterior mean into as many groups
  as skills).
- **Effective K** (categorical intentions, no labels read): the intentions the library's own labelling of
  the demos uses (at least ``MIN_SHARE`` of the pairs), with those that act alike merged: two used
  intentions whose mean actions on the demo states of both differ by less than ``ALIKE`` of the demo
  actions' variance count as one. With more intentions than skills it says how many were found.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from hirl.config import HELD_OUT_SEED
from hirl.envs import make_env
from hirl.envs.base import check_ground_truth, skill_info
from hirl.options.library import OptionLibrary
from hirl.options.segmentation import groups_text
from hirl.rollouts import (  # the batched rollouts scoring runs on, re-exported
    MAX_PARALLEL_ENVS,
    EnvPool,
    Rollouts,
    pool_of,
    run_per_skill_start,
    run_policy_batch,
    skill_starts,
)

__all__ = ["COVERAGE_THRESHOLD", "MAX_PARALLEL_ENVS", "REFERENCE_EPISODES", "EnvPool", "Rollouts", "format_table",
           "read_reference_returns", "reference_returns", "rollout_options", "run_per_skill_start",
           "run_policy_batch", "score", "segmentation_scores", "skill_starts", "write_reference_returns"]

COVERAGE_THRESHOLD = 0.5


def nmi(labels: Any, pred: Any) -> float:
    """Normalised mutual information of two labellings (scikit-learn's, imported when first needed: a process
    that never scores skips its import)."""
    from sklearn.metrics import normalized_mutual_info_score

    return float(normalized_mutual_info_score(labels, pred))


def rollout_options(library: OptionLibrary, *, episodes: int = 50, seed: int = HELD_OUT_SEED,
                    deterministic: bool = True, per_dim: int = 11, progress: str | None = None,
                    pool: EnvPool | None = None) -> Rollouts:
    """Every intention's rollouts (every category, or ``per_dim`` points per dimension of a continuous one);
    ``pool``: envs of the library's env to reuse (default: made and closed here)."""
    codes = library.intention.evaluation_points(per_dim)
    def act(obs: np.ndarray, code: np.ndarray) -> np.ndarray:
        return library.act_codes(obs, code, deterministic=deterministic)

    return run_per_skill_start(pool or library.make_env, act, codes, episodes, seed, progress=progress)


def reference_returns(env_id: str, env_kwargs: dict[str, Any], *, episodes: int, seed: int,
                      progress: str | None = None, pool: EnvPool | None = None) -> dict[str, list[float]]:
    """Mean return of each skill's expert and of uniform random actions, on the evaluation seeds (``pool``:
    envs of that env id and kwargs to reuse; default: made and closed here)."""
    with pool_of(pool or (lambda: make_env(env_id, **env_kwargs))) as envs:
        return _reference_returns(envs, episodes, seed, progress)


REFERENCE_EPISODES = 20
"""Episodes per skill of the experts' and random actions' reference returns (at most the scoring's episodes)."""


def reference_key(env_id: str, env_kwargs: dict[str, Any], eval_episodes: int, seed: int) -> dict[str, Any]:
    """What the reference returns of a scoring with ``eval_episodes`` depend on (stored with them, see
    :func:`write_reference_returns`); its ``episodes`` are the ones :func:`score` measures them on."""
    return json.loads(json.dumps({"env_id": env_id, "env_kwargs": env_kwargs,
                                  "episodes": min(int(eval_episodes), REFERENCE_EPISODES), "seed": int(seed)},
                                 sort_keys=True, default=str))


def write_reference_returns(path: Path, env_id: str, env_kwargs: dict[str, Any], *, eval_episodes: int,
                            seed: int = HELD_OUT_SEED) -> dict[str, Any]:
    """Measure the reference returns that :func:`score` with ``eval_episodes`` would measure, and write them to
    ``path`` (atomically) under their key, for runs that score on the same env and seeds to read."""
    from hirl.checkpoint import atomic_write_bytes

    key = reference_key(env_id, env_kwargs, eval_episodes, seed)
    ref = {"key": key, **reference_returns(env_id, env_kwargs, episodes=key["episodes"], seed=seed)}
    atomic_write_bytes(Path(path), json.dumps(ref, indent=1).encode())
    return ref


def read_reference_returns(path: Path, env_id: str, env_kwargs: dict[str, Any], *, eval_episodes: int,
                           seed: int = HELD_OUT_SEED) -> dict[str, Any] | None:
    """The reference returns in ``path`` where they were measured for this env, kwargs, episodes and seed,
    else None (then :func:`score` measures them)."""
    try:
        ref = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None
    key = reference_key(env_id, env_kwargs, eval_episodes, seed)
    return ref if isinstance(ref, dict) and ref.get("key") == key else None


def _reference_returns(pool: EnvPool, episodes: int, seed: int, progress: str | None) -> dict[str, list[float]]:
    env = pool.take(1)[0]
    base = skill_info(env)
    k = len(base.skill_names)
    rng = np.random.default_rng(seed)
    experts = [base.make_expert(s, rng) for s in range(k)]
    act_space = env.action_space
    assert isinstance(act_space, gym.spaces.Box)

    def expert_fn(obs, codes):
        return np.stack([experts[int(np.argmax(c))](o) for o, c in zip(obs, codes, strict=True)])

    def random_fn(obs, codes):
        return np.stack([rng.uniform(act_space.low, act_space.high).astype(np.float32) for _ in obs])

    eye = [np.eye(k, dtype=np.float32)[s] for s in range(k)]
    ex = run_per_skill_start(pool, expert_fn, eye, episodes, seed,
                             progress=None if progress is None else f"{progress}: experts")
    rnd = run_per_skill_start(pool, random_fn, eye[:1], episodes, seed,
                              progress=None if progress is None else f"{progress}: random actions")
    return {
        "expert": [float(ex.returns[s, :, s].mean()) for s in range(k)],
        "expert_success": [float(ex.success[s, :, s].mean()) for s in range(k)],
        "random": [float(rnd.returns[0, :, s].mean()) for s in range(k)],
    }


def outcome_labels(r: Rollouts) -> np.ndarray:
    """Per rollout, the skill achieved at the end (highest return among those whose test holds), or -1."""
    ret = np.where(r.success, r.returns, -np.inf)
    lab = ret.argmax(-1)
    return np.where(r.success.any(-1), lab, -1)


def behaviour_labels(r: Rollouts, ref: dict[str, list[float]]) -> np.ndarray:
    """Per rollout, the skill whose normalised return it scores highest on, pass or fail (what it most
    resembles; unlike :func:`outcome_labels` it needs no success test to hold)."""
    return normalized_returns(r.returns, ref["expert"], ref["random"]).argmax(-1)


def matched_accuracy(pred: np.ndarray, truth: np.ndarray) -> float:
    """Accuracy after the best one-to-one relabelling of ``pred`` onto ``truth`` (Hungarian)."""
    from scipy.optimize import linear_sum_assignment

    pv, tv = np.unique(pred), np.unique(truth)
    m = np.zeros((len(pv), len(tv)))
    for i, p in enumerate(pv):
        for j, t in enumerate(tv):
            m[i, j] = np.sum((pred == p) & (truth == t))
    rows, cols = linear_sum_assignment(-m)
    return float(m[rows, cols].sum() / len(truth))


def segmentation_scores(library: OptionLibrary, obs: np.ndarray, actions: np.ndarray,
                        labels: np.ndarray, episode: np.ndarray | None = None) -> dict[str, Any]:
    """NMI and matched accuracy of the library's labelling of the demo pairs against their hidden labels.

    ``segmentation_*``: the labelling the library's method makes -- per pair by argmax p(i|s,a) (the paper's),
    or, for a library trained on labelled demo episodes (``--segment episodes`` / ``switches``) and given the
    pairs' ``episode`` ids, one intention per episode / a Viterbi path per episode. ``pair_*``: always argmax
    p(i|s,a) per pair, for comparison."""
    if not library.intention.categorical:
        from sklearn.cluster import KMeans

        with torch.no_grad():
            pred = library.posterior.predict(torch.as_tensor(obs), torch.as_tensor(actions)).numpy()
        k = len(np.unique(labels))
        pred = KMeans(n_clusters=k, n_init=4, random_state=0).fit_predict(pred.reshape(len(pred), -1))
        return {"segmentation_nmi": nmi(labels, pred),
                "segmentation_accuracy": matched_accuracy(pred, labels)}
    pair = library.segment(obs, actions)
    out: dict[str, Any] = {"pair_nmi": nmi(labels, pair),
                           "pair_accuracy": matched_accuracy(pair, labels)}
    mode = library.config.get("segment") or "none"
    if episode is not None and mode in ("episodes", "switches"):
        cost = float(library.config.get("switch_cost", 20.0)) if mode == "switches" else None
        pred = library.segment(obs, actions, episode, switch_cost=cost)
        out.update({"segmentation_nmi": nmi(labels, pred),
                    "segmentation_accuracy": matched_accuracy(pred, labels), "segmentation_by": mode})
        if mode == "switches":
            out["median_boundary_error"] = boundary_error(pred, labels, episode)
    else:
        pred = pair
        out.update({"segmentation_nmi": out["pair_nmi"], "segmentation_accuracy": out["pair_accuracy"],
                    "segmentation_by": "pairs"})
    out.update(effective_intentions(library, obs, actions, pred))
    return out


def boundary_error(pred: np.ndarray, truth: np.ndarray, episode: np.ndarray) -> float | None:
    """Median over the demos' true switches of the steps to the nearest predicted switch in the same demo
    (a demo with no predicted switch counts its length)."""
    from hirl.options.segmentation import episode_bounds

    errs: list[int] = []
    for s, e in episode_bounds(np.asarray(episode)):
        t_true = np.flatnonzero(np.diff(truth[s:e]) != 0) + 1
        t_pred = np.flatnonzero(np.diff(pred[s:e]) != 0) + 1
        for t in t_true:
            errs.append(int(np.abs(t_pred - t).min()) if len(t_pred) else e - s)
    return float(np.median(errs)) if errs else None


def normalized_returns(returns: np.ndarray, expert: list[float], random: list[float]) -> np.ndarray:
    """``(R - R_random) / (R_expert - R_random)`` per (intention, skill); 0 where expert and random tie."""
    ex, rnd = np.asarray(expert, dtype=float), np.asarray(random, dtype=float)
    denom = ex - rnd
    ok = np.abs(denom) > 1e-9
    return np.where(ok, (returns - rnd) / np.where(ok, denom, 1.0), 0.0)


def match_intentions(success: np.ndarray, norm_return: np.ndarray, *, episodes: int) -> dict[int, int]:
    """Skill -> intention, one to one (Hungarian): the most successful episodes in all; among matchings
    with equally many, the highest normalised return (clipped to [0, 1]).

    The tie-break weight is below what one episode of success is worth over the whole matching, so it
    never overrides success; it decides where success cannot (e.g. every intention fails every test).
    """
    from scipy.optimize import linear_sum_assignment

    P, K = success.shape
    eps = 1.0 / (episodes * (min(P, K) + 1))
    gain = success + eps * np.clip(norm_return, 0.0, 1.0)
    rows, cols = linear_sum_assignment(-gain)
    return {int(k): int(p) for p, k in zip(rows, cols, strict=True)}

MIN_SHARE = 0.05
"""An intention labelling less than this share of the demo pairs is not counted as used."""
ALIKE = 0.1
"""Two intentions whose mean actions differ by less than this share of the demo actions' variance act alike."""


def effective_intentions(library: OptionLibrary, obs: np.ndarray, actions: np.ndarray,
                         labels: np.ndarray) -> dict[str, Any]:
    """The effective number of intentions (module docstring) from a labelling of the demo pairs; also the
    intentions used and the groups of used intentions merged as alike."""
    k = library.num_options
    share = np.bincount(labels, minlength=k) / max(1, len(labels))
    used = [i for i in range(k) if share[i] >= MIN_SHARE]
    var = float(np.asarray(actions, np.float64).var(0).sum()) + 1e-12
    means = {i: library.act_codes(obs, np.tile(library.intention.encode(i), (len(obs), 1))) for i in used}
    alike = np.zeros((len(used), len(used)), bool)
    for x, a in enumerate(used):
        for y, b in enumerate(used[x + 1:], start=x + 1):
            both = (labels == a) | (labels == b)
            alike[x, y] = float(((means[a][both] - means[b][both]) ** 2).sum(-1).mean()) / var < ALIKE
    from scipy.sparse.csgraph import connected_components

    _, component = connected_components(alike, directed=False)
    groups: dict[int, list[int]] = {}
    for i, c in zip(used, component, strict=True):
        groups.setdefault(int(c), []).append(i)
    return {"effective_k": len(groups), "intentions_used": used,
            "merged_intentions": [g for g in groups.values() if len(g) > 1]}


def score(library: OptionLibrary, *, episodes: int = 50, seed: int = HELD_OUT_SEED, deterministic: bool = True,
          demos: Any | None = None, rollouts: Rollouts | None = None, progress: bool = False,
          reference: dict[str, Any] | None = None, per_dim: int = 11) -> dict[str, Any]:
    """All the metrics of the module docstring, as one JSON-able dict (``progress``: bars over the episodes;
    ``reference``: the reference returns, as :func:`read_reference_returns` gives them, else measured here;
    ``per_dim``: a continuous intention's codes per dimension, see :func:`rollout_options`)."""
    label = f"score {library.env_id}" if progress else None
    check_ground_truth(library.make_env, library.env_id)
    with EnvPool(library.make_env) as pool:
        r = rollouts or rollout_options(library, episodes=episodes, seed=seed, deterministic=deterministic,
                                        per_dim=per_dim, progress=label, pool=pool)
        ref = reference or reference_returns(library.env_id, library.env_kwargs,
                                             episodes=min(episodes, REFERENCE_EPISODES), seed=seed, progress=label,
                                             pool=pool)
    P, E, K = r.success.shape
    S = r.success.mean(1)  # (P, K)
    R = r.returns.mean(1)
    NR = normalized_returns(R, ref["expert"], ref["random"])
    matched = match_intentions(S, NR, episodes=E)
    per_skill_success, norm_ret = [], []
    for k in range(K):
        p = matched.get(k)
        per_skill_success.append(float(S[p, k]) if p is not None else 0.0)
        norm_ret.append(float(NR[p, k]) if p is not None else 0.0)
    coverage = int(sum(s >= COVERAGE_THRESHOLD for s in per_skill_success))
    outcomes = outcome_labels(r)
    intent = np.repeat(np.arange(P), E)
    metrics: dict[str, Any] = {
        "env_id": library.env_id, "env_kwargs": library.env_kwargs, "skills": list(library.skill_names),
        "intentions": [c.tolist() for c in r.codes], "episodes": E, "seed": seed, "deterministic": deterministic,
        "coverage": coverage, "num_skills": K, "coverage_fraction": coverage / K,
        "per_skill_success": per_skill_success,
        "matched_intention": [matched.get(k) for k in range(K)],
        "normalized_return": norm_ret, "min_normalized_return": float(min(norm_ret)),
        "generation_nmi": nmi(intent, outcomes.reshape(-1)),
        "behaviour_nmi": nmi(intent, behaviour_labels(r, ref).reshape(-1)),
        "success_matrix": S.round(4).tolist(), "return_matrix": R.round(4).tolist(),
        "outcome_counts": [[int(np.sum(outcomes[p] == k)) for k in [*range(K), -1]] for p in range(P)],
        "expert_return": ref["expert"], "expert_success": ref["expert_success"], "random_return": ref["random"],
        "lambda_i": library.config.get("lambda_i"), "generator": library.generator,
        "train_env_steps": library.history.get("env_steps"), "train_wall_time_s": library.history.get("wall_time"),
    }
    by_prior = success_by_prior(library, r, matched, seed)
    if by_prior is not None:
        metrics["per_skill_success_by_prior"] = by_prior
    if demos is not None:
        metrics.update(segmentation_scores(library, demos.obs, demos.actions, demos.labels, demos.episode))
    return metrics


def success_by_prior(library: OptionLibrary, r: Rollouts, matched: dict[int, int], seed: int) -> list[float] | None:
    """Per skill, the success rate of the intention g(i|s_0) prefers at each episode's start among the skill's
    intentions (module docstring), from the same episodes as the success matrix; None without a prior, with
    continuous intentions, or where no skill has more than one intention (it would equal the per-skill
    success)."""
    if library.prior is None or not library.intention.categorical:
        return None
    P, E, K = r.success.shape
    S = r.success.mean(1)
    groups = [sorted({p for p in range(P) if S[p].argmax() == k and S[p, k] > 0}
                     | ({matched[k]} if k in matched else set())) for k in range(K)]
    if all(len(g) <= 1 for g in groups):
        return None
    env = library.make_env()
    try:
        starts = skill_starts(env)
        out = []
        for k, g in enumerate(groups):
            if not g:
                out.append(0.0)
                continue
            options = starts[k] if starts is not None else None
            s0 = np.stack([env.reset(seed=seed + e, options=options)[0] for e in range(E)])
            pick = np.asarray(g)[library.prior_probs(s0)[:, g].argmax(1)]
            out.append(float(r.success[pick, np.arange(E), k].mean()))
    finally:
        env.close()
    return out


def format_table(m: dict[str, Any]) -> str:
    """A readable text table of :func:`score`'s metrics."""
    lines = [f"{m['env_id']} {m['env_kwargs']}  generator={m['generator']}  λ_I={m['lambda_i']}  "
             f"trained {m.get('train_env_steps')} env steps in {float(m.get('train_wall_time_s') or 0):.0f} s",
             f"evaluation: {m['episodes']} episodes per intention, seeds {m['seed']}..{m['seed'] + m['episodes'] - 1}"]
    skills = m["skills"]
    head = "intention".ljust(12) + "".join(s[:10].rjust(11) for s in skills)
    lines += ["success rate per intention x skill:", head]
    def name(code: list[float]) -> str:  # a category's index, or a continuous code (0.05 apart at --codes 41)
        return str(int(np.argmax(code))) if len(code) > 1 else f"{code[0]:+.2f}"

    for code, row in zip(m["intentions"], m["success_matrix"], strict=True):
        lines.append(name(code).ljust(12) + "".join(f"{v:11.2f}" for v in row))
    lines.append("")
    lines.append("skill".ljust(12) + "matched".rjust(9) + "success".rjust(9) + "norm.ret".rjust(10))
    for k, s in enumerate(skills):
        mi = m["matched_intention"][k]
        lines.append(s[:12].ljust(12) + (name(m["intentions"][mi]) if mi is not None else "-").rjust(9)
                     + f"{m['per_skill_success'][k]:9.2f}"
                     + f"{m['normalized_return'][k]:10.2f}")
    if "per_skill_success_by_prior" in m:
        lines.append("success per skill when g(i|s_0) picks among the intentions that do it: "
                     + ", ".join(f"{s} {v:.2f}" for s, v in zip(skills, m["per_skill_success_by_prior"], strict=True)))
    lines.append("")
    lines.append(f"coverage {m['coverage']}/{m['num_skills']}   min normalized return "
                 f"{m['min_normalized_return']:.2f}   generation NMI {m['generation_nmi']:.2f}"
                 f"   behaviour NMI {m.get('behaviour_nmi', float('nan')):.2f}")
    if "segmentation_nmi" in m:
        by = {"episodes": "per demo episode", "switches": "Viterbi per demo"}.get(m.get("segmentation_by", ""),
                                                                                  "per pair")
        lines.append(f"segmentation of the demos ({by}): NMI {m['segmentation_nmi']:.2f}, "
                     f"matched accuracy {m['segmentation_accuracy']:.2f}"
                     + (f"   per pair by p(i|s,a): NMI {m['pair_nmi']:.2f}" if "pair_nmi" in m else ""))
    if "effective_k" in m:
        merged = groups_text(m["merged_intentions"]) or "none"
        lines.append(f"effective K {m['effective_k']} of {len(m['intentions'])}: the demos' labelling uses "
                     f"intentions {m['intentions_used']}; merged as alike: {merged}")
    return "\n".join(lines)

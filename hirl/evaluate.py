"""Scoring a discovered option library against the hidden skills (labels are used here only).

- Generation: roll out pi(.|., i) for every intention (every category, or a grid over [-1, 1]) on the
  same seeded episodes (each skill scored on its own start where skills start differently, e.g. the
  gripper-pusher's grasp from the table and push from the block in hand); classify each rollout by
  which skill's success test holds at its end; build the intention x skill success matrix; match
  intentions to skills (Hungarian, maximising success; ties broken by normalised return).
  **coverage** = skills whose matched intention succeeds in at least half its episodes / skills;
  **per-skill success** = success rate of the matched intention; **normalized return** =
  (R - R_random) / (R_expert - R_random) of the matched intention, and its **minimum** over skills;
  **generation NMI** between intention and outcome over all rollouts; **behaviour NMI** the same with
  each rollout labelled by the skill it scores the highest normalised return on, pass or fail.
- Segmentation: argmax p(i|s,a) on the demonstration pairs vs their hidden labels: NMI and
  Hungarian-matched accuracy (continuous intentions: k-means of the posterior mean into as many groups
  as skills).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from scipy.optimize import linear_sum_assignment
from sklearn.metrics import normalized_mutual_info_score
from tqdm.auto import tqdm

from hirl.envs import make_env
from hirl.envs.base import skill_info
from hirl.options.library import OptionLibrary

COVERAGE_THRESHOLD = 0.5


@dataclass
class Rollouts:
    """Batched rollouts: ``success[p, e, k]``, ``returns[p, e, k]``, ``effector[p, e, t, 2]``."""

    codes: np.ndarray
    success: np.ndarray
    returns: np.ndarray
    effector: np.ndarray
    scenes: list[dict[str, Any]]


def _scene(env: gym.Env) -> dict[str, Any]:
    base = env.unwrapped
    for attr in ("targets", "goals"):
        if hasattr(base, attr):
            return {"targets": np.asarray(getattr(base, attr)).tolist()}
    return {}


def skill_starts(env: gym.Env) -> list[dict[str, Any]] | None:
    """Per skill, the reset options of its own start (e.g. the gripper-pusher's grasp from the table, push
    from the block in hand), or None when every skill starts alike."""
    base = skill_info(env)
    fn = getattr(base, "skill_reset_options", None)
    if fn is None:
        return None
    opts = [dict(fn(k)) for k in range(len(base.skill_names))]
    return None if all(o == opts[0] for o in opts) else opts


MAX_PARALLEL_ENVS = 16
"""At most this many envs are alive at once in a batched rollout (robosuite envs are heavy: three scorings
of 64 gripper-pushers each beside two trainings ran this 24 GiB machine out of memory); the jobs run in
waves that reuse them."""


class EnvPool:
    """Envs made by ``make_env`` on demand and reused by every batched rollout given the pool, closed once at
    the end (a robosuite env costs ~0.2 s to build and ~0.2 s to close; a scoring runs a dozen batches).
    Reuse is exact: every episode starts from a seeded reset."""

    def __init__(self, make_env: Callable[[], gym.Env], max_envs: int = MAX_PARALLEL_ENVS):
        self.make_env, self.max_envs = make_env, max_envs
        self.envs: list[gym.Env] = []

    def take(self, n: int) -> list[gym.Env]:
        """``min(n, max_envs)`` envs (at least one), made now where the pool has fewer."""
        want = max(1, min(n, self.max_envs))
        while len(self.envs) < want:
            self.envs.append(self.make_env())
        return self.envs[:want]

    def close(self) -> None:
        for env in self.envs:
            env.close()
        self.envs = []

    def __enter__(self) -> EnvPool:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _pool(make_env: Callable[[], gym.Env] | EnvPool, max_envs: int) -> tuple[EnvPool, bool]:
    """The pool to use and whether this call owns it (and must close it)."""
    if isinstance(make_env, EnvPool):
        return make_env, False
    return EnvPool(make_env, max_envs), True


def run_policy_batch(make_env: Callable[[], gym.Env] | EnvPool, policy_fn, codes: list[np.ndarray], episodes: int,
                     seed: int, *, same_scene: bool = False, options: dict[str, Any] | None = None,
                     max_envs: int = MAX_PARALLEL_ENVS, progress: str | None = None) -> Rollouts:
    """Run ``policy_fn(obs_batch, code_batch) -> actions`` for every code on episodes seeded
    ``seed .. seed+episodes-1`` (the same scenes for every code; all ``seed`` with ``same_scene``),
    in lockstep waves of at most ``max_envs`` envs (those of ``make_env`` when it is an :class:`EnvPool`);
    ``options`` go to every reset. ``progress``: the label of a progress bar over the episodes (None: no bar)."""
    pool, owned = _pool(make_env, max_envs)
    try:
        return _run_waves(pool, policy_fn, codes, episodes, seed, same_scene, options, max_envs, progress)
    finally:
        if owned:
            pool.close()


def _run_waves(pool: EnvPool, policy_fn, codes: list[np.ndarray], episodes: int, seed: int, same_scene: bool,
               options: dict[str, Any] | None, max_envs: int, progress: str | None) -> Rollouts:
    jobs = [(p, e) for p in range(len(codes)) for e in range(episodes)]
    n_jobs = len(jobs)
    envs = pool.take(min(n_jobs, max_envs))
    k = len(skill_info(envs[0]).skill_names)
    returns = np.zeros((n_jobs, k))
    success = np.zeros((n_jobs, k), bool)
    paths: list[list[np.ndarray]] = [[] for _ in range(n_jobs)]
    scenes: list[dict[str, Any]] = [{} for _ in range(episodes)]
    bar = tqdm(total=n_jobs, desc=progress, unit="ep", disable=progress is None, leave=False)
    for start in range(0, n_jobs, len(envs)):
        wave = list(range(start, min(start + len(envs), n_jobs)))
        obs = np.stack([envs[w].reset(seed=seed + (0 if same_scene else jobs[j][1]), options=options)[0]
                        for w, j in enumerate(wave)])
        for w, j in enumerate(wave):
            if jobs[j][0] == 0:
                scenes[jobs[j][1]] = _scene(envs[w])
        code_arr = np.stack([codes[jobs[j][0]] for j in wave]).astype(np.float32)
        alive = np.ones(len(wave), bool)
        while alive.any():
            actions = policy_fn(obs, code_arr)
            for w in np.flatnonzero(alive):
                j = wave[w]
                o, _, term, trunc, info = envs[w].step(actions[w])
                obs[w] = o
                returns[j] += info["skill_rewards"]
                success[j] = info["skill_success"]
                paths[j].append(np.asarray(info["effector"], float)[:2] if "effector" in info
                                else np.full(2, np.nan))
                if term or trunc:
                    alive[w] = False
        bar.update(len(wave))
    bar.close()
    P = len(codes)
    t_max = max(len(p) for p in paths)
    effector = np.full((n_jobs, t_max, 2), np.nan)
    for j, p in enumerate(paths):
        effector[j, :len(p)] = np.asarray(p)
    return Rollouts(codes=np.stack(codes), success=success.reshape(P, episodes, k),
                    returns=returns.reshape(P, episodes, k), effector=effector.reshape(P, episodes, t_max, 2),
                    scenes=scenes)


def run_per_skill_start(make_env: Callable[[], gym.Env] | EnvPool, policy_fn, codes: list[np.ndarray],
                        episodes: int, seed: int, progress: str | None = None) -> Rollouts:
    """:func:`run_policy_batch`, where each skill's success and return come from episodes on that skill's own
    start (:func:`skill_starts`); the effector paths are those of the first skill's start."""
    pool, owned = _pool(make_env, MAX_PARALLEL_ENVS)
    try:
        starts = skill_starts(pool.take(1)[0])
        if starts is None:
            return run_policy_batch(pool, policy_fn, codes, episodes, seed, progress=progress)
        runs = [run_policy_batch(pool, policy_fn, codes, episodes, seed, options=o,
                                 progress=None if progress is None else f"{progress}, start {o}") for o in starts]
    finally:
        if owned:
            pool.close()
    k = len(starts)
    success = np.stack([runs[s].success[..., s] for s in range(k)], -1)
    returns = np.stack([runs[s].returns[..., s] for s in range(k)], -1)
    return Rollouts(codes=runs[0].codes, success=success, returns=returns, effector=runs[0].effector,
                    scenes=runs[0].scenes)


def rollout_options(library: OptionLibrary, *, episodes: int = 50, seed: int = 10_000, deterministic: bool = True,
                    per_dim: int = 11, progress: str | None = None, pool: EnvPool | None = None) -> Rollouts:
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
    pool, owned = (pool, False) if pool is not None else (EnvPool(lambda: make_env(env_id, **env_kwargs)), True)
    try:
        return _reference_returns(pool, episodes, seed, progress)
    finally:
        if owned:
            pool.close()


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
        return {"segmentation_nmi": float(normalized_mutual_info_score(labels, pred)),
                "segmentation_accuracy": matched_accuracy(pred, labels)}
    pair = library.segment(obs, actions)
    out: dict[str, Any] = {"pair_nmi": float(normalized_mutual_info_score(labels, pair)),
                           "pair_accuracy": matched_accuracy(pair, labels)}
    mode = library.config.get("segment") or "none"
    if episode is not None and mode in ("episodes", "switches"):
        cost = float(library.config.get("switch_cost", 20.0)) if mode == "switches" else None
        pred = library.segment(obs, actions, episode, switch_cost=cost)
        out.update({"segmentation_nmi": float(normalized_mutual_info_score(labels, pred)),
                    "segmentation_accuracy": matched_accuracy(pred, labels), "segmentation_by": mode})
        if mode == "switches":
            out["median_boundary_error"] = boundary_error(pred, labels, episode)
    else:
        out.update({"segmentation_nmi": out["pair_nmi"], "segmentation_accuracy": out["pair_accuracy"],
                    "segmentation_by": "pairs"})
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
    P, K = success.shape
    eps = 1.0 / (episodes * (min(P, K) + 1))
    gain = success + eps * np.clip(norm_return, 0.0, 1.0)
    rows, cols = linear_sum_assignment(-gain)
    return {int(k): int(p) for p, k in zip(rows, cols, strict=True)}


def score(library: OptionLibrary, *, episodes: int = 50, seed: int = 10_000, deterministic: bool = True,
          demos: Any | None = None, rollouts: Rollouts | None = None, progress: bool = False) -> dict[str, Any]:
    """All the metrics of the module docstring, as one JSON-able dict (``progress``: bars over the episodes)."""
    label = f"score {library.env_id}" if progress else None
    with EnvPool(library.make_env) as pool:
        r = rollouts or rollout_options(library, episodes=episodes, seed=seed, deterministic=deterministic,
                                        progress=label, pool=pool)
        ref = reference_returns(library.env_id, library.env_kwargs, episodes=min(episodes, 20), seed=seed,
                                progress=label, pool=pool)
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
        "generation_nmi": float(normalized_mutual_info_score(intent, outcomes.reshape(-1))),
        "behaviour_nmi": float(normalized_mutual_info_score(intent, behaviour_labels(r, ref).reshape(-1))),
        "success_matrix": S.round(4).tolist(), "return_matrix": R.round(4).tolist(),
        "outcome_counts": [[int(np.sum(outcomes[p] == k)) for k in [*range(K), -1]] for p in range(P)],
        "expert_return": ref["expert"], "expert_success": ref["expert_success"], "random_return": ref["random"],
        "lambda_i": library.config.get("lambda_i"), "generator": library.generator,
        "train_env_steps": library.history.get("env_steps"), "train_wall_time_s": library.history.get("wall_time"),
    }
    if demos is not None:
        metrics.update(segmentation_scores(library, demos.obs, demos.actions, demos.labels, demos.episode))
    return metrics


def format_table(m: dict[str, Any]) -> str:
    """A readable text table of :func:`score`'s metrics."""
    lines = [f"{m['env_id']} {m['env_kwargs']}  generator={m['generator']}  λ_I={m['lambda_i']}  "
             f"trained {m.get('train_env_steps')} env steps in {float(m.get('train_wall_time_s') or 0):.0f} s",
             f"evaluation: {m['episodes']} episodes per intention, seeds {m['seed']}..{m['seed'] + m['episodes'] - 1}"]
    skills = m["skills"]
    head = "intention".ljust(12) + "".join(s[:10].rjust(11) for s in skills)
    lines += ["success rate per intention x skill:", head]
    for code, row in zip(m["intentions"], m["success_matrix"], strict=True):
        name = str(int(np.argmax(code))) if len(code) > 1 else f"{code[0]:+.1f}"
        lines.append(name.ljust(12) + "".join(f"{v:11.2f}" for v in row))
    lines.append("")
    lines.append("skill".ljust(12) + "matched".rjust(9) + "success".rjust(9) + "norm.ret".rjust(10))
    for k, s in enumerate(skills):
        mi = m["matched_intention"][k]
        lines.append(s[:12].ljust(12) + str(mi).rjust(9) + f"{m['per_skill_success'][k]:9.2f}"
                     + f"{m['normalized_return'][k]:10.2f}")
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
    return "\n".join(lines)

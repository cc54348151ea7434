"""Batched, seeded rollouts of a policy over intention codes: the machinery scoring, reports and switching
run on. Every episode starts from a seeded reset, so the same seeds give the same rollouts whichever envs
(fresh or reused, in one wave or several) run them."""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from tqdm.auto import tqdm

from hirl.envs.base import skill_info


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


@contextlib.contextmanager
def pool_of(make_env: Callable[[], gym.Env] | EnvPool, max_envs: int = MAX_PARALLEL_ENVS) -> Iterator[EnvPool]:
    """``make_env`` itself when it is a pool (its owner closes it), else a pool of its envs closed on exit."""
    if isinstance(make_env, EnvPool):
        yield make_env
        return
    with EnvPool(make_env, max_envs) as pool:
        yield pool


def run_policy_batch(make_env: Callable[[], gym.Env] | EnvPool, policy_fn, codes: list[np.ndarray], episodes: int,
                     seed: int, *, same_scene: bool = False, options: dict[str, Any] | None = None,
                     max_envs: int = MAX_PARALLEL_ENVS, progress: str | None = None) -> Rollouts:
    """Run ``policy_fn(obs_batch, code_batch) -> actions`` for every code on episodes seeded
    ``seed .. seed+episodes-1`` (the same scenes for every code; all ``seed`` with ``same_scene``),
    in lockstep waves of at most ``max_envs`` envs (those of ``make_env`` when it is an :class:`EnvPool`);
    ``options`` go to every reset. ``progress``: the label of a progress bar over the episodes (None: no bar)."""
    with pool_of(make_env, max_envs) as pool:
        return _run_waves(pool, policy_fn, codes, episodes, seed, same_scene, options, max_envs, progress)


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
    with pool_of(make_env) as pool:
        starts = skill_starts(pool.take(1)[0])
        if starts is None:
            return run_policy_batch(pool, policy_fn, codes, episodes, seed, progress=progress)
        runs = [run_policy_batch(pool, policy_fn, codes, episodes, seed, options=o,
                                 progress=None if progress is None else f"{progress}, start {o}") for o in starts]
    k = len(starts)
    success = np.stack([runs[s].success[..., s] for s in range(k)], -1)
    returns = np.stack([runs[s].returns[..., s] for s in range(k)], -1)
    return Rollouts(codes=runs[0].codes, success=success, returns=returns, effector=runs[0].effector,
                    scenes=runs[0].scenes)

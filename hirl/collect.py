"""Expert demos collected by rolling out an env's experts: one skill per demo, skills in turn, from each
skill's own start (:func:`collect_demos`); or full-task demos that chain the skills' experts, the switch
recorded only in hidden per-step labels. :mod:`hirl.demos` writes them to a file."""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from hirl.envs import make_env
from hirl.envs.base import check_skill, skill_info
from hirl.errors import HirlError
from hirl.rough import Roughness, roughen


def collect_demos(
    env_id: str,
    *,
    episodes: int,
    env_kwargs: dict[str, Any] | None = None,
    seed: int = 0,
    skills: list[int] | None = None,
    only_successful: bool = True,
    end_on_success: tuple[int, ...] = (),
    after_success: int = 0,
    chain: bool = False,
    rough: Roughness | None = None,
    progress: bool = True,
    control: Any = None,
) -> list[dict[str, Any]]:
    """Roll out the env's experts, skills in turn, and return the demos (dicts of arrays and labels).

    Episode ``e`` resets with seed ``seed + e`` and its expert draws noise from ``seed``'s stream, so the
    same arguments give the same demos. With ``only_successful`` a failed expert episode is replaced (and
    experts that keep failing are an error); without it every episode is kept, its ``success`` recorded.
    Demos of the skills in ``end_on_success`` stop at the first step where the skill's success test holds
    (a chained skill such as the gripper-pusher's grasp is over once done; what follows is the next skill's),
    or ``after_success`` steps later (what the expert does just after: the grasp keeps the block lifted).

    ``chain``: every demo is the env's full task (``FULL_TASK``, e.g. the gripper-pusher's grasp then push
    from the table, ending when the task succeeds) done by the experts in turn, each until its skill's success
    test holds; the demo records nothing about where it switched except the hidden per-step ``labels``
    (scoring only). A demo is kept when the task succeeds.

    ``rough``: the experts act as a person teleoperating does (:mod:`hirl.rough`: noise, pauses, random
    actions, detours), their draws from the same stream.

    ``control``: an object whose ``stop_requested`` turns true to stop (a signal, :func:`hirl.checkpoint.
    stop_on_signal`): the episode under way is finished and the demos so far are returned.
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if chain:
        return _collect_chains(env_id, episodes=episodes, env_kwargs=env_kwargs, seed=seed,
                               only_successful=only_successful, rough=rough, progress=progress, control=control)
    env = make_env(env_id, **(env_kwargs or {}))
    base = skill_info(env)
    names = base.skill_names
    skills = list(range(len(names))) if skills is None else [int(s) for s in skills]
    for s in end_on_success:
        check_skill(s, names)
    rng = np.random.default_rng(seed)
    tries = dict.fromkeys(skills, 0)
    reset_options = getattr(base, "skill_reset_options", None)

    def one(index: int, ep_seed: int) -> dict[str, Any]:
        skill = skills[index % len(skills)]
        tries[skill] += 1
        expert = _roughened(base.make_expert(skill, rng), rough, rng, env)
        obs, _ = env.reset(seed=ep_seed, options=reset_options(skill) if reset_options else None)
        rec = _Record()
        left: int | None = None  # steps to go once the skill's test held (end_on_success)
        done = False
        info: dict[str, Any] = {}
        while not done:
            action = expert(obs)
            nxt, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
            rec.add(obs, nxt, action, float(info["skill_rewards"][skill]), bool(terminated))
            obs = nxt
            if left is None and skill in end_on_success and bool(info["skill_success"][skill]):
                left = int(after_success)
            if left is not None:
                if left <= 0:
                    break
                left -= 1
        return {**rec.arrays(), "skill": skill, "skill_name": names[skill], "seed": ep_seed,
                "success": bool(info["skill_success"][skill])}

    def give_up(demos: list[dict[str, Any]], attempt: int) -> str:
        passed = {k: sum(d["skill"] == k for d in demos) for k in skills}
        counts = ", ".join(f"{names[k]} {passed[k]} of {tries[k]}" for k in skills)
        return (f"{env_id}: the experts keep failing their own skill's test ({counts} episodes passed): "
                f"{len(demos)} of {episodes} demos after {attempt} episodes. Train the experts further (`hirl "
                f"experts --resume`), or keep failed episodes too with --keep-failed")

    return _collect(env, one, give_up, episodes=episodes, seed=seed, only_successful=only_successful,
                    desc=f"demos {env_id}", progress=progress, control=control)


def pass_counts(demos: Iterable[Mapping[str, Any]]) -> dict[str, tuple[int, int]]:
    """Per skill name, (demos kept, expert episodes tried), from each demo's ``skill_name`` and ``replaced`` (the
    failed episodes dropped before it, :func:`collect_demos`): demo dicts, or a demo file's groups' attrs."""
    counts: dict[str, list[int]] = {}
    for d in demos:
        c = counts.setdefault(str(d["skill_name"]), [0, 0])
        c[0] += 1
        c[1] += 1 + int(d.get("replaced", 0))
    return {k: (kept, tried) for k, (kept, tried) in counts.items()}


def _roughened(expert: Any, rough: Roughness | None, rng: np.random.Generator, env: Any) -> Any:
    if rough is None or not rough.any:
        return expert
    return roughen(expert, rough, rng, env.action_space.low, env.action_space.high)


class _Record:
    """One demo's arrays as they are recorded, step by step (with the hidden per-step skill, for chains)."""

    def __init__(self) -> None:
        self.rows: dict[str, list[Any]] = {"obs": [], "next_obs": [], "actions": [], "rewards": [], "dones": []}

    def add(self, obs: np.ndarray, nxt: np.ndarray, action: np.ndarray, reward: float, terminated: bool,
            label: int | None = None) -> None:
        for key, v in (("obs", obs), ("next_obs", nxt), ("actions", action), ("rewards", reward),
                       ("dones", terminated)):
            self.rows[key].append(v)
        if label is not None:
            self.rows.setdefault("labels", []).append(label)

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(v) for k, v in self.rows.items()}


def _collect(env: Any, one: Callable[[int, int], dict[str, Any]],
             give_up: Callable[[list[dict[str, Any]], int], str], *, episodes: int, seed: int,
             only_successful: bool, desc: str, progress: bool, control: Any = None) -> list[dict[str, Any]]:
    """Episodes ``one(index, seed + attempt)`` until ``episodes`` demos are kept (with ``only_successful``,
    those that passed); a :class:`HirlError` with ``give_up``'s message after 10 x episodes + 100 attempts.
    Each kept demo's ``replaced``: the failed episodes of its skill dropped just before it (its expert's
    pass rate is what a file of demos that all pass does not show). ``env`` (the one ``one`` steps) is closed at
    the end, whatever happened."""
    demos: list[dict[str, Any]] = []
    attempt = replaced = 0
    bar = tqdm(total=episodes, desc=desc, disable=not progress, unit="ep")
    try:
        while len(demos) < episodes and not getattr(control, "stop_requested", False):
            if attempt > 10 * episodes + 100:
                raise HirlError(give_up(demos, attempt))
            demo = one(len(demos), seed + attempt)
            attempt += 1
            if only_successful and not demo["success"]:
                replaced += 1
                continue
            demos.append({**demo, "replaced": replaced})
            replaced = 0
            bar.update(1)
    finally:
        bar.close()
        env.close()
    return demos


def _collect_chains(env_id: str, *, episodes: int, env_kwargs: dict[str, Any] | None, seed: int,
                    only_successful: bool, rough: Roughness | None, progress: bool,
                    control: Any = None) -> list[dict[str, Any]]:
    """Full-task demos: the experts of the skills in order, each until its success test holds."""
    from hirl.envs import full_task_of

    task = full_task_of(env_id)
    if task is None:
        raise HirlError(f"{env_id} has no chained full task (FULL_TASK on the env class): --chain needs one")
    env = make_env(env_id, **{**(env_kwargs or {}), **task, "terminate_on_success": True})
    base = skill_info(env)
    names = base.skill_names
    rng = np.random.default_rng(seed)

    def one(index: int, ep_seed: int) -> dict[str, Any]:
        experts = [_roughened(base.make_expert(k, rng), rough, rng, env) for k in range(len(names))]
        obs, _ = env.reset(seed=ep_seed)
        rec = _Record()
        done, phase = False, 0
        info: dict[str, Any] = {}
        while not done:
            action = experts[phase](obs)
            nxt, reward, terminated, truncated, info = env.step(action)
            done = terminated or truncated
            rec.add(obs, nxt, action, float(reward), bool(terminated), label=phase)
            obs = nxt
            if phase < len(names) - 1 and bool(info["skill_success"][phase]):
                phase += 1
        return {**rec.arrays(), "skill": -1, "skill_name": "chain", "seed": ep_seed,
                "success": bool(info.get("is_success", False))}

    def give_up(demos: list[dict[str, Any]], attempt: int) -> str:
        return (f"{env_id}: the chained experts keep failing the full task ({len(demos)} of {episodes} demos after "
                f"{attempt} episodes); keep failed episodes too with --keep-failed")

    return _collect(env, one, give_up, episodes=episodes, seed=seed, only_successful=only_successful,
                    desc=f"chained demos {env_id}", progress=progress, control=control)

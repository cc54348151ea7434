"""The options run in turn on the env's full task with no trained high level (scoring, and composition's
baselines): the **manual switch** (each skill's matched intention in the task's order, switching when its
skill's success test holds: it reads the test, so it is an upper reference) and the **learned switch**
(the option argmax g(i|s) picks at the start, the next where g says the running option ends: no test, no
training). Both run on the same seeded full-task episodes as the composed agent."""

from __future__ import annotations

from typing import Any

import numpy as np
from tqdm.auto import tqdm

from hirl.config import HELD_OUT_SEED
from hirl.envs import full_task_of
from hirl.options.library import OptionLibrary
from hirl.rollouts import MAX_PARALLEL_ENVS


def full_task_kwargs(env: OptionLibrary | str) -> dict[str, Any] | None:
    """The env kwargs of the env's full task (``FULL_TASK`` on the env class: the gripper-pusher's grasp
    then push from the table), or None for envs whose skills are not chained. ``env``: an id or a library."""
    return full_task_of(env if isinstance(env, str) else env.env_id)


def matched_intentions(library: OptionLibrary) -> list[int]:
    """Intention matched to each skill, from the library's stored metrics (``hirl evaluate`` writes them)."""
    m = library.metrics or {}
    got = m.get("matched_intention")
    if not got:
        raise ValueError(f"option library {library.path}: no intention matched to every skill in its metrics; "
                         "run `hirl evaluate` on it first")
    if any(g is None for g in got):
        missed = [name for name, g in zip(library.skill_names, got, strict=False) if g is None]
        raise ValueError(f"option library {library.path}: no intention does {', '.join(missed)} "
                         "(see the warnings of `hirl discover`)")
    return [int(g) for g in got]


def _chain_on_task(library: OptionLibrary, first: Any, switch: Any, *, episodes: int, seed: int,
                   deterministic: bool, task: dict[str, Any], desc: str, progress: bool) -> dict[str, Any]:
    """Run the library's options on the full task in lockstep waves: ``first(obs) -> option`` at a reset,
    then after every env step ``switch(obs, option, info) -> option``. Returns success, switch counts and
    the option each step ran (episode 0)."""
    envs = [library.make_env(**task) for _ in range(min(episodes, MAX_PARALLEL_ENVS))]
    success = np.zeros(episodes, bool)
    switches = np.zeros(episodes, int)
    first_switch = np.full(episodes, -1)
    used = np.zeros((episodes, max(1, library.num_options)), bool)
    trace: list[int] = []
    bar = tqdm(total=episodes, desc=desc, unit="ep", disable=not progress, leave=False)
    for start in range(0, episodes, len(envs)):
        wave = list(range(start, min(start + len(envs), episodes)))
        obs = np.stack([envs[w].reset(seed=seed + e)[0] for w, e in enumerate(wave)])
        option = [int(first(obs[w])) for w in range(len(wave))]
        alive = np.ones(len(wave), bool)
        t = 0
        while alive.any():
            codes = np.stack([library.intention.encode(o) for o in option])
            actions = library.act_codes(obs, codes, deterministic=deterministic)
            for w in np.flatnonzero(alive):
                e = wave[w]
                used[e, option[w]] = True
                if e == 0:
                    trace.append(option[w])
                o, _, term, trunc, info = envs[w].step(actions[w])
                obs[w] = o
                success[e] = bool(info.get("is_success", False))
                if term or trunc:
                    alive[w] = False
                    continue
                nxt = int(switch(o, option[w], info))
                if nxt != option[w]:
                    switches[e] += 1
                    if first_switch[e] < 0:
                        first_switch[e] = t
                    option[w] = nxt
            t += 1
        bar.update(len(wave))
    bar.close()
    for env in envs:
        env.close()
    both = used.all(1)
    return {"success": float(success.mean()), "episodes": episodes, "seed": seed, "task": task,
            "switched_fraction": float((switches > 0).mean()),
            "mean_switch_step": float(first_switch[first_switch >= 0].mean()) if (first_switch >= 0).any() else None,
            "all_options_in_successes": float(both[success].mean()) if success.any() else None,
            "trace_episode_0": trace}


def manual_switch_or_why_not(library: OptionLibrary, **kwargs: Any) -> dict[str, Any]:
    """:func:`manual_switch` with ``kwargs``, or ``{"skipped": why}`` where the library has no switch to score (a
    skill no intention does, a library not scored yet, an env with no chained full task)."""
    try:
        return manual_switch(library, **kwargs)
    except ValueError as exc:
        return {"skipped": str(exc)}


def manual_switch(library: OptionLibrary, *, episodes: int = 100, seed: int = 30_000, deterministic: bool = True,
                  order: tuple[int, ...] = (0, 1), env_kwargs: dict[str, Any] | None = None,
                  progress: bool = False) -> dict[str, Any]:
    """The paper's manual switch on the full task: run the intention matched to skill ``order[0]`` until
    that skill's success test holds, then the next one's, ...; success = the task's ``is_success`` when the
    episode ends (at the horizon; earlier with ``env_kwargs={"terminate_on_success": True}``, as composition
    scores it). ``env_kwargs`` replace the full task's kwargs. Episodes are seeded ``seed .. seed+episodes-1``
    and run in lockstep waves."""
    task = full_task_kwargs(library) if env_kwargs is None else dict(env_kwargs)
    if task is None:
        raise ValueError(f"{library.env_id} has no chained full task (no FULL_TASK on the env)")
    plan = [matched_intentions(library)[k] for k in order]

    def switch(obs: np.ndarray, option: int, info: dict[str, Any]) -> int:
        phase = plan.index(option)
        if phase < len(order) - 1 and info["skill_success"][order[phase]]:
            return plan[phase + 1]
        return option

    r = _chain_on_task(library, lambda obs: plan[0], switch, episodes=episodes, seed=seed,
                       deterministic=deterministic, task=task, desc="manual switch", progress=progress)
    return {"manual_switch_success": r["success"], "manual_switch_episodes": episodes,
            "manual_switch_seed": seed, "manual_switch_plan": plan, "manual_switch_task": task,
            "switched_fraction": r["switched_fraction"], "mean_switch_step": r["mean_switch_step"]}


def learned_switch(library: OptionLibrary, *, episodes: int = 100, seed: int = HELD_OUT_SEED,
                   deterministic: bool = True, env_kwargs: dict[str, Any] | None = None,
                   progress: bool = False) -> dict[str, Any]:
    """The options chained by their own prior, with no high-level training: at a reset run argmax g(.|s);
    where the running option ends (g(its intention | s) < the library's termination) run argmax g(.|s)."""
    if library.prior is None:
        raise ValueError(f"option library {library.path}: no state-dependent prior (trained with --prior uniform)")
    task = full_task_kwargs(library) if env_kwargs is None else dict(env_kwargs)
    if task is None:
        raise ValueError(f"{library.env_id} has no chained full task (no FULL_TASK on the env)")

    def switch(obs: np.ndarray, option: int, info: dict[str, Any]) -> int:
        p = library.prior_probs(obs)
        return int(p.argmax()) if p[option] < library.termination else option

    r = _chain_on_task(library, lambda obs: int(library.prior_probs(obs).argmax()), switch, episodes=episodes,
                       seed=seed, deterministic=deterministic, task=task, desc="learned switch", progress=progress)
    return {"learned_switch_success": r["success"], "learned_switch_episodes": episodes, "learned_switch_seed": seed,
            "learned_switch_task": task, "switched_fraction": r["switched_fraction"],
            "mean_switch_step": r["mean_switch_step"], "both_options_in_successes": r["all_options_in_successes"],
            "plan_episode_0": _runs(r["trace_episode_0"])}


def _runs(trace: list[int]) -> list[list[int]]:
    """``[option, steps]`` runs of a per-step option trace."""
    out: list[list[int]] = []
    for o in trace:
        if out and out[-1][0] == o:
            out[-1][1] += 1
        else:
            out.append([o, 1])
    return out

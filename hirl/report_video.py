"""Episodes as pictures: the manual switch's episode on the full task as a time-lapse strip and a GIF (the
paper's Fig. 6), and a composed agent's episode the same way (``hirl evaluate AGENT --video``)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from hirl.config import HELD_OUT_SEED
from hirl.options.library import OptionLibrary


def switch_episode_frames(lib: OptionLibrary, *, seed: int = 30_000, size: tuple[int, int] = (256, 256),
                          every: int = 2) -> tuple[list[np.ndarray], list[int], int]:
    """Frames of one manual-switch episode on the full task (every ``every`` steps), the step of each frame,
    and the step where the switch happened (-1: never)."""
    from hirl.switching import full_task_kwargs, matched_intentions

    task = full_task_kwargs(lib)
    assert task is not None
    plan = matched_intentions(lib)
    env = lib.make_env(**task, render_mode="rgb_array", render_size=size)
    obs, _ = env.reset(seed=seed)

    def frame() -> np.ndarray:
        return np.asarray(env.render())

    frames, steps = [frame()], [0]
    phase, switched, t, done = 0, -1, 0, False
    while not done:
        action = lib.act(obs, plan[phase])
        obs, _, term, trunc, info = env.step(action)
        t += 1
        if phase == 0 and info["skill_success"][0]:
            phase, switched = 1, t
        if t % every == 0 or term or trunc:
            frames.append(frame())
            steps.append(t)
        done = term or trunc
    env.close()
    return frames, steps, switched


def time_lapse(lib: OptionLibrary, path: Path, gif: Path | None = None, *, seed: int = 30_000,
               panels: int = 6) -> Path:
    """Fig. 6 of the paper: the manual switch (e.g. grasp intention, then push intention) as a strip of frames;
    with ``gif`` also the whole episode as an animated GIF (20 fps / ``every``)."""
    frames, steps, switched = switch_episode_frames(lib, seed=seed)
    names = lib.skill_names
    tags = [names[0] if switched < 0 or t < switched else names[1] for t in steps]
    title = (f"manual switch: {names[0]} intention until its test holds (t={switched}), then {names[1]} intention")
    return _strip(frames, steps, tags, title, path, gif, panels=panels)


def _strip(frames: list[np.ndarray], steps: list[int], tags: list[str], title: str, path: Path,
           gif: Path | None, *, panels: int = 6) -> Path:
    """A strip of ``panels`` frames spread over the episode (PNG) and, with ``gif``, all of them animated."""
    pick = np.linspace(0, len(frames) - 1, min(panels, len(frames))).round().astype(int)
    fig, axes = plt.subplots(1, len(pick), figsize=(2.4 * len(pick), 2.6), squeeze=False)
    for ax, i in zip(axes[0], pick, strict=True):
        ax.imshow(frames[i])
        ax.set_title(f"t={steps[i]} ({tags[i]})", fontsize=9)
        ax.axis("off")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    if gif is not None:
        from PIL import Image

        imgs = [Image.fromarray(f) for f in frames]
        imgs[0].save(gif, save_all=True, append_images=imgs[1:], duration=100, loop=0)
    return path


def agent_video(agent: Any, gif: str | os.PathLike[str], *, seed: int = HELD_OUT_SEED, every: int = 2,
                size: tuple[int, int] = (256, 256)) -> Path:
    """One full-task episode of a composed (or flat) agent: an animated GIF at ``gif`` and a strip of frames
    beside it (same name, ``.png``), each frame tagged with the option running."""
    gif = Path(gif)
    gif.parent.mkdir(parents=True, exist_ok=True)
    frames: list[np.ndarray] = []
    steps: list[int] = []
    tags: list[str] = []
    tag, t = ["start"], [0]
    env: Any = None

    def hook(obs: np.ndarray, info: dict[str, Any]) -> None:
        t[0] += 1
        if t[0] % every == 0:
            frames.append(np.asarray(env.render()))
            steps.append(t[0])
            tags.append(tag[0])

    env = agent.make_env(on_env_step=hook, render_mode="rgb_array", render_size=size)
    obs, _ = env.reset(seed=seed)
    frames.append(np.asarray(env.render()))
    steps.append(0)
    tags.append("start")
    done, info = False, {}
    while not done:
        action = agent.act(obs)
        hier = agent.kind == "hierarchical" and np.asarray(action).size == 1
        tag[0] = f"option {int(np.asarray(action).item())}" if hier else agent.kind
        obs, _, term, trunc, info = env.step(action)
        done = term or trunc
    env.close()
    outcome = "success" if info.get("is_success") else "failure"
    title = f"{agent.kind} agent on {agent.env_id}, seed {seed}: {outcome} after {t[0]} env steps"
    _strip(frames, steps, tags, title, gif.with_suffix(".png"), gif)
    return gif

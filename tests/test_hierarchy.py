"""Stage two (hirl.hierarchy, hirl.agent): the option-picking env, `hirl compose` (learning, baselines,
checkpoints), agents on disk.

The learning test composes options discovered on the point mass (goals 0 and 1) on its chained task
"visit goal 0, then reach goal 1" (sparse reward). Measured when written (seed 0, 30k env steps of
discovery, 20k of composition, ~30 s in all): the composed agent 1.00 over 50 episodes, flat PPO with the
same 20k env steps 0.00, the manual switch 1.00. It fails if the option env, the frozen options or the
high-level PPO break (a high-level policy that picks at random succeeds in ~25 % of the episodes).
"""

from __future__ import annotations

import json
import os

import gymnasium as gym
import numpy as np
import pytest
import torch
from written import stray

from hirl.cli import main
from hirl.config import ComposeConfig, DiscoverConfig
from hirl.demos import load_demos
from hirl.errors import CheckpointError, ConfigError, HirlError
from hirl.evaluate import score
from hirl.hierarchy import Agent, OptionEnv, compose, evaluate_agent, full_task_env, task_kwargs
from hirl.options.library import OptionLibrary
from hirl.options.trainer import IntentionGAN

# one worker runs this module's tests (pytest-xdist --dist loadgroup), so the library below is trained once
pytestmark = pytest.mark.xdist_group("compose_library")


@pytest.fixture(scope="module")
def pm_library(pm_demos, pm_estep, tmp_path_factory):
    """Point-mass options (2 goals) discovered from 40 unlabelled demos (the E-step's labels from the pytest
    run's cache); scored, so goals are matched."""
    demos = pm_demos
    out = tmp_path_factory.mktemp("pmlib")
    pm_estep(out / "run")
    cfg = DiscoverConfig(demos=demos, out=out / "run", steps=16_384, n_steps=512, gamma=0.99, lambda_i=0.2,
                         seed=0, progress=False, eval_episodes=0, bc_steps=0)  # the library its tests were measured on
    lib = IntentionGAN(config=cfg, demos=load_demos(demos)).learn().to_library()
    lib.save(out / "library")
    lib.save_metrics(score(lib, episodes=20, demos=load_demos(demos)))
    assert lib.metrics["coverage"] == 2, lib.metrics["success_matrix"]
    return out / "library"


def test_pointmass_sequence_task():
    env = gym.make("hirl/PointMass-v0", task="sequence", horizon=60, terminate_on_success=True)
    base = env.unwrapped
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    experts = [base.make_expert(k, rng) for k in (0, 1)]
    # goal 1 alone is not the task
    for _ in range(25):
        obs, r, term, _, info = env.step(experts[1](obs))
        assert r == 0.0 and not term and not info["is_success"]
    phase = 0
    for _ in range(60):
        obs, r, term, trunc, info = env.step(experts[phase](obs))
        phase = 1 if info["skill_success"][0] else phase
        if term or trunc:
            break
    assert term and r == 1.0 and info["is_success"] and info["shaped_reward"] == 1.0
    with pytest.raises(ValueError, match="num_goals >= 2"):
        gym.make("hirl/PointMass-v0", num_goals=1, task="sequence")


def test_option_env_runs_frozen_options_for_option_steps(pm_library):
    lib = OptionLibrary.load(pm_library)
    before = lib.state_fingerprint()
    env = OptionEnv(full_task_env(lib.env_id, task_kwargs(lib.env_id)), lib, option_steps=7)
    assert env.action_space == gym.spaces.Discrete(2)
    assert env.observation_space == lib.observation_space
    obs, _ = env.reset(seed=3)
    obs2, _, _, _, info = env.step(1)
    assert info["option_steps"] == 7 and info["option"] == 1 and obs2.shape == obs.shape
    # the same as running the option by hand for 7 env steps
    raw = full_task_env(lib.env_id, task_kwargs(lib.env_id))
    o, _ = raw.reset(seed=3)
    for _ in range(7):
        o, *_ = raw.step(lib.act(o, 1))
    np.testing.assert_allclose(o, obs2, atol=1e-6)
    assert lib.state_fingerprint() == before


def test_options_of_another_env_or_space_are_refused(pm_library, tmp_path):
    lib = OptionLibrary.load(pm_library)
    with pytest.raises(HirlError, match="discovered on hirl/PointMass-v0"):
        compose(ComposeConfig(library=pm_library, env="hirl/MultiReacher-v0", out=tmp_path / "x", progress=False))
    with pytest.raises(CheckpointError, match="observation space"):
        OptionEnv(gym.make("hirl/PointMass-v0", num_goals=3, task="sequence"), lib)
    with pytest.raises(CheckpointError, match="observation space"):
        compose(ComposeConfig(library=pm_library, env_kwargs='{"num_goals": 3}', out=tmp_path / "y", progress=False))
    with pytest.raises(HirlError, match="no chained full task"):
        task_kwargs("hirl/MultiReacher-v0")
    with pytest.raises(ConfigError, match="option_steps"):
        ComposeConfig(option_steps=0)


@pytest.mark.timeout(300)
def test_composed_agent_solves_the_chain_and_flat_ppo_does_not(pm_library, tmp_path):
    lib = OptionLibrary.load(pm_library)
    before = lib.state_fingerprint()
    cfg = ComposeConfig(library=pm_library, out=tmp_path / "c", steps=20_000, option_steps=10, seed=0,
                        flat_baseline=True, eval_episodes=50, progress=False)
    agents = compose(cfg)
    hier, flat = agents["hierarchical"], agents["flat"]
    assert hier.metrics["full_task_success"] >= 0.9, hier.metrics
    assert flat.metrics["full_task_success"] <= 0.3, flat.metrics
    assert hier.training["env_steps"] >= 20_000 and flat.training["env_steps"] >= 20_000
    assert hier.training["env_steps"] < 20_000 + 2 * 10  # stops within one decision per env
    assert OptionLibrary.load(tmp_path / "c" / "agent" / "options").state_fingerprint() == before
    assert hier.library is not None and hier.library.state_fingerprint() == before  # frozen: never trained
    summary = json.loads((tmp_path / "c" / "summary.json").read_text())
    assert summary["manual_switch"]["manual_switch_success"] >= 0.9
    assert summary["hierarchical"]["full_task_success"] == hier.metrics["full_task_success"]
    # round trip: the loaded agent acts the same and scores the same
    loaded = Agent.load(tmp_path / "c" / "agent")
    obs = np.random.default_rng(0).normal(size=(16, 8)).astype(np.float32)
    np.testing.assert_array_equal(loaded.act(obs), hier.act(obs))
    assert evaluate_agent(loaded, episodes=50) == hier.metrics


def test_agent_refuses_tampered_options(pm_library, tmp_path):
    cfg = ComposeConfig(library=pm_library, out=tmp_path / "c", steps=500, eval_episodes=0, progress=False)
    compose(cfg)
    other = OptionLibrary.load(tmp_path / "c" / "agent" / "options")
    for p in other.policy.parameters():
        p.data += 0.01
    other.save(tmp_path / "c" / "agent" / "options")
    with pytest.raises(CheckpointError, match="not the ones the agent was trained over"):
        Agent.load(tmp_path / "c" / "agent")
    with pytest.raises(CheckpointError, match="not an agent"):
        Agent.load(tmp_path)


def test_compose_runs_an_extra_callback_in_each_training(pm_library, tmp_path):
    from stable_baselines3.common.callbacks import BaseCallback

    class Counter(BaseCallback):
        """Counts the env steps the options ran, per training it was given to."""

        def __init__(self) -> None:
            super().__init__()
            self.env_steps: list[int] = []

        def _on_training_start(self) -> None:
            self.env_steps.append(0)

        def _on_step(self) -> bool:
            self.env_steps[-1] += sum(int(i.get("option_steps", 1)) for i in self.locals["infos"])
            return True

    cb = Counter()
    agents = compose(ComposeConfig(library=pm_library, out=tmp_path / "c", steps=500, option_steps=5, prior_init=0,
                                   flat_baseline=True, eval_episodes=0, progress=False), callback=cb)
    # it saw every step of both trainings, hierarchical first, in env steps
    assert cb.env_steps == [agents["hierarchical"].training["env_steps"], agents["flat"].training["env_steps"]]


def test_compose_resumes_from_its_checkpoint(pm_library, tmp_path):
    out = tmp_path / "c"
    base = {"library": pm_library, "out": out, "option_steps": 5, "n_steps": 32, "checkpoint_every": 500,
            "eval_episodes": 0, "progress": False}
    compose(ComposeConfig(steps=1_500, **base))
    ck = out / "checkpoint_hierarchical.pt"
    assert ck.exists()
    with pytest.raises(HirlError, match="--resume"):
        compose(ComposeConfig(steps=3_000, **base))
    agent = compose(ComposeConfig(steps=3_000, resume=True, **base))["hierarchical"]
    assert 3_000 <= agent.training["env_steps"] < 3_000 + 2 * 5
    assert agent.training["episode_env_steps"][0] < 1_500  # the history of the first part was kept
    for key, value in (("option_steps", 6), ("seed", 1), ("learning_rate", 1e-3), ("gamma", 0.9)):
        with pytest.raises(CheckpointError, match=f"trained with {key}="):  # every setting, not a chosen few
            compose(ComposeConfig(steps=4_000, resume=True, **{**base, key: value}))
    from hirl.config.compose import RUN_OPTIONS, SETTINGS

    assert {"seed", "learning_rate", "option_steps", "prior_init"} <= set(SETTINGS)
    assert {"library", "out", "steps", "eval_episodes", "progress", "resume"} <= set(RUN_OPTIONS)


def test_a_crashed_and_resumed_compose_is_the_run_left_alone(pm_library, tmp_path):
    """The episodes under way at the checkpoint are replayed (hirl.envs.episode_record): the agent and its
    history after the resume are those of the run that never stopped, bit for bit."""
    from stable_baselines3.common.callbacks import BaseCallback

    class Crash(BaseCallback):
        def _on_step(self) -> bool:
            if self.model.num_timesteps * 5 >= 900:  # past the checkpoint at 500 env steps
                raise KeyboardInterrupt
            return True

    base = {"library": pm_library, "option_steps": 5, "n_steps": 32, "checkpoint_every": 500, "eval_episodes": 0,
            "progress": False, "flat_baseline": False, "steps": 1_200}
    whole = compose(ComposeConfig(out=tmp_path / "a", **base))["hierarchical"]
    with pytest.raises(KeyboardInterrupt):
        compose(ComposeConfig(out=tmp_path / "b", **base), callback=Crash())
    resumed = compose(ComposeConfig(out=tmp_path / "b", resume=True, **base))["hierarchical"]
    torch.testing.assert_close(resumed.policy.state_dict(), whole.policy.state_dict(), rtol=0, atol=0)
    assert {k: v for k, v in resumed.training.items() if k != "wall_time"} == \
        {k: v for k, v in whole.training.items() if k != "wall_time"}


def test_cli_compose_then_evaluate_with_video(pm_library, tmp_path, capsys):
    out = tmp_path / "c"
    assert main(["compose", str(pm_library), "--out", str(out), "--steps", "600", "--eval-episodes", "3",
                 "--no-progress"]) == 0
    assert (out / "agent" / "agent.json").exists()
    capsys.readouterr()
    assert main(["evaluate", str(out), "--episodes", "3", "--json", "--video", str(tmp_path / "ep.gif")]) == 0
    m = json.loads(capsys.readouterr().out)
    assert m["agent"] == "hierarchical" and m["episodes"] == 3 and 0 <= m["full_task_success"] <= 1
    from PIL import Image

    assert Image.open(tmp_path / "ep.gif").n_frames >= 3
    assert (tmp_path / "ep.png").stat().st_size > 5_000
    assert main(["compose", str(tmp_path / "nowhere"), "--out", str(out)]) == 2


def test_compose_killed_with_sigkill_resumes(pm_library, tmp_path, kill_after_checkpoint):
    """A real `hirl compose` process killed mid-run continues from its last checkpoint with --resume."""
    import subprocess
    import sys

    out = tmp_path / "c"
    args = [sys.executable, "-m", "hirl.cli", "compose", str(pm_library), "--out", str(out), "--option-steps", "5",
            "--n-steps", "32", "--checkpoint-every", "1000", "--eval-episodes", "0", "--no-progress"]
    done = kill_after_checkpoint([*args, "--steps", "1000000"], out / "checkpoint_hierarchical.pt", "env_steps")
    assert 0 < done < 1_000_000
    cwd, tmp = tmp_path / "cwd", tmp_path / "tmp"  # the resumed process writes only into its --out
    cwd.mkdir()
    tmp.mkdir()
    r = subprocess.run([*args, "--steps", str(done + 2000), "--resume"], capture_output=True, text=True, timeout=300,
                       cwd=cwd, env={**os.environ, "TMPDIR": str(tmp)})
    assert r.returncode == 0, r.stderr
    agent = Agent.load(out / "agent")
    assert done + 2000 <= agent.training["env_steps"] < done + 2000 + 10
    assert agent.training["episode_env_steps"][0] < done  # what was learnt before the kill is kept
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c", "cwd", "tmp"] and list(cwd.iterdir()) == []
    assert stray(tmp) == []


def test_unsafe_or_broken_agent_files_are_refused(pm_library, tmp_path):
    import pickle

    import torch

    d = tmp_path / "c"
    compose(ComposeConfig(library=pm_library, out=d, steps=300, eval_episodes=0, progress=False))
    agent_dir = d / "agent"

    class Evil:
        def __reduce__(self):
            return (print, ("pwned",))

    good = (agent_dir / "policy.pt").read_bytes()
    torch.save({"format": 1, "kind": "hirl-agent", "policy": Evil()}, agent_dir / "policy.pt",
               pickle_protocol=pickle.HIGHEST_PROTOCOL)
    with pytest.raises(CheckpointError, match="refused"):
        Agent.load(agent_dir)
    (agent_dir / "policy.pt").write_bytes(good[: len(good) // 2])
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        Agent.load(agent_dir)
    (agent_dir / "policy.pt").write_bytes(good)
    Agent.load(agent_dir)
    meta = json.loads((agent_dir / "agent.json").read_text())
    (agent_dir / "agent.json").write_text(json.dumps({**meta, "format": 99}))
    with pytest.raises(CheckpointError, match="newer"):
        Agent.load(agent_dir)
    (agent_dir / "agent.json").write_text("{not json")
    with pytest.raises(CheckpointError, match="not valid JSON"):
        Agent.load(agent_dir)
    # a compose checkpoint of another kind of run is refused by name
    (d / "checkpoint_hierarchical.pt").write_bytes((d / "agent" / "options" / "weights.pt").read_bytes())
    with pytest.raises(CheckpointError, match="expected 'hirl-compose-checkpoint'"):
        compose(ComposeConfig(library=pm_library, out=d, steps=600, resume=True, eval_episodes=0, progress=False))


@pytest.mark.heavy
def test_a_flat_baseline_beside_or_started_before_the_options_is_the_one_trained_after(pm_library, tmp_path):
    """--flat-baseline trains flat PPO in its own process beside the hierarchical agent, then scores the manual
    switch there; hirl run starts it with discovery (it needs no options) and compose waits for it. Either way,
    the same agents and scores as compose training them one after the other."""
    from hirl.hierarchy import load_library_for, start_flat_baseline

    base = {"library": pm_library, "steps": 800, "option_steps": 5, "n_steps": 32, "eval_episodes": 2,
            "flat_baseline": True, "progress": False}
    after = compose(ComposeConfig(out=tmp_path / "after", parallel=False, **base))
    beside = compose(ComposeConfig(out=tmp_path / "beside", parallel=True, **base))
    cfg = ComposeConfig(out=tmp_path / "early", force=True, **base)
    _, env_id, kw = load_library_for(cfg)
    (tmp_path / "early").mkdir()
    early = compose(cfg, flat=start_flat_baseline(cfg, env_id, json.loads(json.dumps(kw))))
    for run, kinds in ((beside, ("hierarchical", "flat")), (early, ("flat",))):
        for kind in kinds:
            a, b = run[kind].policy.state_dict(), after[kind].policy.state_dict()
            assert all(torch.equal(a[k], b[k]) for k in a), kind
            assert run[kind].metrics == after[kind].metrics, kind
    sums = {d: json.loads((tmp_path / d / "summary.json").read_text()) for d in ("after", "beside", "early")}
    assert sums["beside"]["flat"]["env_steps"] >= 800
    # the manual switch, scored in the flat process, scores as in this one
    for d in ("beside", "early"):
        assert sums[d]["manual_switch"] == sums["after"]["manual_switch"], d
        assert "manual_switch_success" in sums[d]["manual_switch"]
    assert not (tmp_path / "beside" / "manual_switch.json").exists()


def test_a_library_with_a_skill_no_intention_does_gets_its_report_without_the_manual_switch(pm_library, tmp_path,
                                                                                           capsys):
    """A split that missed a skill (a weak run's library: a skill matched to no intention) still gets its
    report and figures; the manual switch, which needs an intention per skill, is neither drawn nor scored,
    and the report says why."""
    import shutil

    from hirl.report import write_report

    copy = tmp_path / "lib"
    shutil.copytree(pm_library, copy)
    lib = OptionLibrary.load(copy)
    lib.save_metrics({**lib.metrics, "matched_intention": [lib.metrics["matched_intention"][0], None]})
    report = write_report([copy], tmp_path / "r", episodes=2).read_text()
    assert "Manual switch on the full task: not scored (" in report and "no intention does goal1" in report
    assert (tmp_path / "r" / "final_positions.png").exists() and not (tmp_path / "r" / "time_lapse.png").exists()
    assert "no manual-switch figure" in capsys.readouterr().err


def test_report_figures_drawn_in_a_process_are_the_ones_drawn_in_the_report(pm_library, tmp_path):
    """hirl run draws the report's figures of the options in a process while the composition trains: the same
    figures and report as drawn by write_report itself."""
    from hirl.report import start_library_figures, write_report

    here = write_report([pm_library], tmp_path / "here", episodes=2)
    there = write_report([pm_library], tmp_path / "there", episodes=2,
                         figures=start_library_figures([pm_library], tmp_path / "there", episodes=2))
    assert here.read_text().replace("/here", "") == there.read_text().replace("/there", "")
    names = sorted(p.name for p in (tmp_path / "here").iterdir())
    assert names == sorted(p.name for p in (tmp_path / "there").iterdir()) and "final_positions.png" in names
    for name in ("final_positions.png", "heatmap.png"):
        assert (tmp_path / "here" / name).read_bytes() == (tmp_path / "there" / name).read_bytes(), name

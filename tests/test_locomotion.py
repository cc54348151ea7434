"""Walker-2D / Humanoid multi-task envs and the SAC experts hirl trains for them (`hirl experts`)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

from hirl.demos import collect_demos
from hirl.envs.expert_policy import load_expert
from hirl.errors import CheckpointError
from hirl.experts import ExpertRun


@pytest.mark.parametrize("env_id", ["hirl/MultiWalker-v0", "hirl/MultiHumanoid-v0"])
def test_behaviour_rewards_and_early_falls(env_id):
    env = gym.make(env_id)
    base = env.unwrapped
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    steps = 0
    while steps < 300:
        _, r, term, trunc, info = env.step(rng.uniform(-0.4, 0.4, env.action_space.shape).astype(np.float32))
        steps += 1
        assert r == 0.0  # the mixture has no task of its own
        fwd, back = info["skill_rewards"][:2]
        assert fwd - back == pytest.approx(2 * base._forward_reward_weight * info["x_velocity"])
        if term or trunc:
            break
    if steps < base.min_steps:  # fell early: no behaviour succeeded
        assert not info["skill_success"].any()


@pytest.mark.parametrize("env_id", ["hirl/MultiWalker-v0", "hirl/MultiHumanoid-v0"])
def test_a_fall_fails_every_behaviour(env_id):
    """300 steps at 2 m/s pass the forward test, unless the episode ends in a fall."""
    env = gym.make(env_id)
    base = env.unwrapped
    env.reset(seed=0)
    zi = 1 if env_id == "hirl/MultiWalker-v0" else 2
    qpos, qvel = base.data.qpos.copy(), base.data.qvel.copy()
    outcome = {}
    for name, z in (("upright", float(qpos[zi])), ("fallen", 0.3)):
        q = qpos.copy()
        q[zi] = z
        base.set_state(q, qvel)
        base._reset_stats()
        base._t, base._vx_sum = 300, 600.0  # an episode so far of 300 steps at 2 m/s
        _, _, term, _, info = env.step(np.zeros(env.action_space.shape, np.float32))
        outcome[name] = (term, bool(info["skill_success"][0]))
    assert outcome["upright"] == (False, True)
    assert outcome["fallen"] == (True, False)


def test_no_experts_is_a_clear_error(tmp_path):
    from hirl.errors import HirlError

    with pytest.raises(HirlError, match="hirl experts --env hirl/MultiWalker-v0"):
        gym.make("hirl/MultiWalker-v0").unwrapped.make_expert(0, np.random.default_rng(0))
    env = gym.make("hirl/MultiHumanoid-v0", experts=str(tmp_path))  # a folder without the backward expert
    with pytest.raises(HirlError, match=r"backward.pt: no backward expert.*--skills 1"):
        env.unwrapped.make_expert(1, np.random.default_rng(0))


def test_expert_training_resumes_and_feeds_demos(tmp_path):
    kw = {"env_id": "hirl/MultiWalker-v0", "env_kwargs": {}, "skill": 1, "out": tmp_path, "seed": 0,
          "checkpoint_every": 200, "learning_starts": 100, "net_arch": (32, 32)}
    run = ExpertRun(steps=300, **kw)
    run.learn(progress=False)
    assert run.checkpoint_path.exists() and run.expert_path.exists()
    again = ExpertRun(steps=500, **kw)
    again.learn(resume=True, progress=False)
    assert again.learner.num_timesteps == 500
    assert again.return_steps[: len(run.return_steps)] == run.return_steps  # the history before is kept
    env = gym.make("hirl/MultiWalker-v0", experts=str(tmp_path))
    pol = load_expert(again.expert_path, env.observation_space, env.action_space)
    assert env.action_space.contains(pol.predict(env.reset(seed=0)[0], deterministic=True)[0])
    expert = env.unwrapped.make_expert(1, np.random.default_rng(0))
    obs, _ = env.reset(seed=1)
    assert env.action_space.contains(expert(obs))
    hum = gym.make("hirl/MultiHumanoid-v0")
    with pytest.raises(CheckpointError, match="observation space"):
        load_expert(again.expert_path, hum.observation_space, hum.action_space)
    demos = collect_demos("hirl/MultiWalker-v0", env_kwargs={"experts": str(tmp_path)}, episodes=1, skills=[1],
                          only_successful=False, progress=False)
    assert demos[0]["skill_name"] == "backward" and len(demos[0]["actions"]) > 0


def test_a_crashed_and_resumed_expert_training_is_the_run_left_alone(tmp_path):
    """The checkpoint is written between two env steps with the episode under way recorded: after a resume
    the networks, the entropy coefficient and the returns are those of the run that never stopped."""
    from stable_baselines3.common.callbacks import BaseCallback

    class Crash(BaseCallback):
        def _on_step(self) -> bool:
            if self.model.num_timesteps >= 330:  # past the checkpoint at 200
                raise KeyboardInterrupt
            return True

    kw = {"env_id": "hirl/MultiWalker-v0", "env_kwargs": {}, "skill": 2, "seed": 0, "steps": 450,
          "checkpoint_every": 200, "learning_starts": 100, "net_arch": (32, 32)}
    whole = ExpertRun(out=tmp_path / "a", **kw)
    whole.learn(progress=False)
    with pytest.raises(KeyboardInterrupt):
        ExpertRun(out=tmp_path / "b", **kw).learn(progress=False, callback=Crash())
    resumed = ExpertRun(out=tmp_path / "b", **kw)
    resumed.learn(resume=True, progress=False)
    torch.testing.assert_close(resumed.learner.get_parameters(), whole.learner.get_parameters(), rtol=0, atol=0)
    assert float(resumed.learner.log_ent_coef.detach()) == float(whole.learner.log_ent_coef.detach())
    assert (resumed.returns, resumed.return_steps) == (whole.returns, whole.return_steps)


def test_cli_experts_refuses_to_overwrite(tmp_path, capsys):
    from hirl.cli import main

    args = ["experts", "--out", str(tmp_path), "--skills", "2", "--steps", "150", "--learning-starts", "100",
            "--eval-episodes", "0", "--no-progress"]
    assert main(args) == 0
    assert (tmp_path / "jump.pt").exists()
    assert main(args) == 2 and "--force" in capsys.readouterr().err
    assert main([*args[:4], "7", *args[5:]]) == 2
    assert "out of range" in capsys.readouterr().err
    # --eval-only measures what is there and trains nothing
    before = (tmp_path / "jump.pt").stat().st_mtime_ns
    ev = ["experts", "--out", str(tmp_path), "--eval-only", "--eval-episodes", "2"]
    assert main(ev) == 0
    err = capsys.readouterr().err
    assert "jump: return" in err and "falls" in err and "x velocity" in err and "forward:" not in err
    assert (tmp_path / "jump.pt").stat().st_mtime_ns == before
    assert main([*ev, "--skills", "0"]) == 2 and "no expert forward" in capsys.readouterr().err
    assert main([*ev, "--resume"]) == 2 and "--eval-only" in capsys.readouterr().err
    # a 150-step expert falls: demos of passing episodes only is a clear error, --keep-failed keeps them
    demos = ["demos", "--env", "hirl/MultiWalker-v0", "--env-kwargs", f'{{"experts": "{tmp_path}"}}', "--skills", "2",
             "--episodes", "1", "--out", str(tmp_path / "d.hdf5"), "--no-progress"]
    assert main(demos) == 2
    err = capsys.readouterr().err
    assert "jump 0 of 111 episodes passed" in err and "--keep-failed" in err and "Traceback" not in err
    assert not (tmp_path / "d.hdf5").exists()
    assert main([*demos, "--keep-failed"]) == 0
    assert "1 demos" in (err := capsys.readouterr().err) and "0 passed" in err
    from hirl.demos import load_demos
    assert load_demos(tmp_path / "d.hdf5").num_episodes == 1


def test_jump_pays_for_air_not_for_standing_tall():
    env = gym.make("hirl/MultiWalker-v0")
    base = env.unwrapped
    env.reset(seed=0)
    jump = base.skill_names.index("jump")
    qpos, qvel = base.data.qpos.copy(), base.data.qvel.copy()
    rewards = {}
    for name, dz, vz in (("stand", 0.0, 0.0), ("tiptoe", 0.12, 0.0), ("air", 0.35, 0.0), ("rise", 0.0, 1.0)):
        q, v = qpos.copy(), qvel.copy()
        q[1], v[1] = base.z_stand + dz, vz
        base.set_state(q, v)
        base._reset_stats()
        rewards[name] = env.step(np.zeros(env.action_space.shape, np.float32))[4]["skill_rewards"][jump]
    assert rewards["tiptoe"] == pytest.approx(rewards["stand"], abs=0.05)  # no pay for standing on the toes
    assert rewards["air"] > rewards["stand"] + 1.0
    assert rewards["rise"] > rewards["stand"] + 0.5


def test_expert_warm_start_from_another_run(tmp_path, capsys):
    from hirl.cli import main

    base = ["experts", "--skills", "1", "--steps", "150", "--learning-starts", "100", "--eval-episodes", "0",
            "--no-progress"]
    assert main([*base, "--out", str(tmp_path / "a")]) == 0
    src = tmp_path / "a" / "backward.ckpt"
    assert main([*base, "--out", str(tmp_path / "b"), "--init-from", str(src)]) == 0
    run = ExpertRun(env_id="hirl/MultiWalker-v0", env_kwargs={}, skill=1, out=tmp_path / "c", steps=10)
    run.warm_start(src)
    ref = ExpertRun(env_id="hirl/MultiWalker-v0", env_kwargs={}, skill=1, out=tmp_path / "a", steps=150)
    ref.load_checkpoint()
    for p, q in zip(run.learner.actor.parameters(), ref.learner.actor.parameters(), strict=True):
        assert torch.equal(p, q)
    assert run.learner.num_timesteps == 0 and run.init_from == str(src)
    other = ExpertRun(env_id="hirl/MultiWalker-v0", env_kwargs={}, skill=2, out=tmp_path / "d", steps=10)
    with pytest.raises(CheckpointError, match="same env and skill"):
        other.warm_start(src)
    (tmp_path / "f").mkdir()
    (tmp_path / "f" / "jump.ckpt").write_bytes(src.read_bytes())  # another skill's checkpoint under jump's name
    renamed = ExpertRun(env_id="hirl/MultiWalker-v0", env_kwargs={}, skill=2, out=tmp_path / "f", steps=10)
    with pytest.raises(CheckpointError, match="use another --out"):
        renamed.load_checkpoint()
    assert main([*base[:2], "0", "1", *base[3:], "--out", str(tmp_path / "e"), "--init-from", str(src)]) == 2
    assert "one --skills" in capsys.readouterr().err


@pytest.mark.parametrize("skill", [0, 1, 2])
def test_shipped_walker_experts_do_their_behaviour(skill):
    """The experts in experts/walker (made by `hirl experts`, see the README) load and pass their own test."""
    from pathlib import Path

    d = Path(__file__).resolve().parents[1] / "experts" / "walker"
    env = gym.make("hirl/MultiWalker-v0", experts=str(d))
    base = env.unwrapped
    done_ok = 0
    for e in range(3):
        obs, _ = env.reset(seed=70_000 + e)
        expert = base.make_expert(skill, np.random.default_rng(e))
        done = False
        while not done:
            obs, _, term, trunc, info = env.step(expert(obs))
            done = term or trunc
        others = [k for k in range(3) if k != skill]
        assert not info["skill_success"][others].any()  # never another behaviour
        done_ok += bool(info["skill_success"][skill])
    assert done_ok >= 2


def test_expert_checkpoint_of_other_networks_is_refused(tmp_path):
    small = ExpertRun(env_id="hirl/MultiWalker-v0", env_kwargs={}, skill=0, out=tmp_path, steps=120,
                      learning_starts=100, net_arch=(32, 32))
    small.learn(progress=False)
    big = ExpertRun(env_id="hirl/MultiWalker-v0", env_kwargs={}, skill=0, out=tmp_path, steps=10)
    with pytest.raises(CheckpointError, match=r"forward\.ckpt: weights do not fit"):
        big.load_checkpoint()


def test_humanoid_observes_its_state_by_default():
    env = gym.make("hirl/MultiHumanoid-v0")
    obs, _ = env.reset(seed=0)
    data = env.unwrapped.data
    assert obs.shape == (45,)
    np.testing.assert_allclose(obs, np.concatenate([data.qpos[2:], data.qvel]), rtol=1e-6)
    full = gym.make("hirl/MultiHumanoid-v0", **{k: True for k in env.unwrapped.STATE_ONLY})
    assert full.observation_space.shape == (348,)


def test_ship_writes_a_small_checkpoint_that_continues_with_init_from(tmp_path, capsys):
    from hirl.checkpoint import load_checkpoint
    from hirl.cli import main
    from hirl.envs.expert_policy import load_expert

    base = ["experts", "--skills", "0", "--learning-starts", "100", "--eval-episodes", "0", "--no-progress"]
    ship = tmp_path / "ship"
    assert main([*base, "--steps", "300", "--out", str(tmp_path / "a"), "--ship", str(ship)]) == 0
    small = ship / "forward.ckpt"
    full_ck = load_checkpoint(tmp_path / "a" / "forward.ckpt", kind="hirl-expert-checkpoint")
    small_ck = load_checkpoint(small, kind="hirl-expert-checkpoint")
    assert len(full_ck["replay"]["observations"]) == 300 and "replay" not in small_ck
    for name, t in full_ck["learner"]["policy"].items():
        assert torch.equal(t, small_ck["learner"]["policy"][name])
    env = gym.make("hirl/MultiWalker-v0")
    load_expert(ship / "forward.pt", env.observation_space, env.action_space)
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "forward.ckpt").write_bytes(small.read_bytes())
    assert main([*base, "--steps", "400", "--out", str(tmp_path / "b"), "--resume"]) == 2
    assert "--init-from" in capsys.readouterr().err  # a shipped copy is not resumed with an empty buffer
    assert main([*base, "--steps", "200", "--out", str(tmp_path / "c"), "--init-from", str(small)]) == 0
    assert "in all 500 env steps" in capsys.readouterr().err
    run = ExpertRun(env_id="hirl/MultiWalker-v0", env_kwargs={}, skill=0, out=tmp_path / "c", steps=200)
    run.load_checkpoint()
    assert run.totals()["env_steps"] == 500 and run.learner.num_timesteps == 200
    assert main([*base, "--steps", "300", "--out", str(ship), "--ship", str(ship)]) == 2
    assert "another directory" in capsys.readouterr().err


def test_sigterm_stops_expert_training_with_a_checkpoint_that_resumes(tmp_path, sigterm_once_learning):
    """A long `hirl experts` run stopped by SIGTERM writes its checkpoint at the step it reached (not the last
    periodic one), ships it when asked, exits 130 naming --resume, and --resume continues from that step."""
    import sys

    from hirl.checkpoint import load_checkpoint

    out, ship = tmp_path / "e", tmp_path / "ship"
    cmd = [sys.executable, "-m", "hirl.cli", "experts", "--skills", "0", "--steps", "1000000", "--learning-starts",
           "100", "--checkpoint-every", "1000000", "--eval-episodes", "0", "--no-progress", "--out", str(out),
           "--ship", str(ship)]
    rc, err = sigterm_once_learning(cmd, out / "tb" / "forward_1")  # 3 s: some hundred steps, past learning_starts
    assert rc == 130, err
    assert "stopped by a signal at" in err and "--resume" in err
    ck = load_checkpoint(out / "forward.ckpt", kind="hirl-expert-checkpoint")
    n = int(ck["num_timesteps"])
    assert 100 < n < 1_000_000 and len(ck["replay"]["observations"]) == n  # written between two steps
    assert f"stopped by a signal at {n} of" in err
    assert (out / "forward.pt").exists() and (ship / "forward.ckpt").exists()
    run = ExpertRun(env_id="hirl/MultiWalker-v0", env_kwargs={}, skill=0, out=out, steps=n + 50)
    run.learn(resume=True, progress=False)
    assert run.learner.num_timesteps == n + 50 and not run.stopped


def test_refill_puts_the_warm_started_policys_own_steps_in_the_fresh_buffer(tmp_path, capsys):
    from hirl.cli import main

    base = ["experts", "--skills", "0", "--eval-episodes", "0", "--no-progress"]
    ship = tmp_path / "ship"
    assert main([*base, "--steps", "300", "--learning-starts", "100", "--out", str(tmp_path / "a"),
                 "--ship", str(ship)]) == 0
    small = ship / "forward.ckpt"
    assert main([*base, "--steps", "50", "--out", str(tmp_path / "x"), "--refill", "100"]) == 2
    assert "--init-from" in capsys.readouterr().err
    assert main([*base, "--steps", "50", "--learning-starts", "0", "--out", str(tmp_path / "b"),
                 "--init-from", str(small), "--refill", "200"]) == 0
    assert "in all 550 env steps" in capsys.readouterr().err  # the source's 300, the refill's 200, 50 trained

    run = ExpertRun(env_id="hirl/MultiWalker-v0", env_kwargs={}, skill=0, out=tmp_path / "c", steps=10,
                    learning_starts=0)
    run.warm_start(small)
    run.refill(400)
    buf = run.learner.replay_buffer
    assert buf is not None and buf.size() == 400 and run.totals()["env_steps"] == 700
    obs, act = torch.as_tensor(buf.observations[:400, 0]), torch.as_tensor(buf.actions[:400, 0])
    actor = run.learner.actor
    with torch.no_grad():  # the stored actions are the actor's own draws, far likelier under it than random ones
        mean, log_std, _ = actor.get_action_dist_params(obs)
        dist = actor.action_dist.proba_distribution(mean, log_std)
        uniform = torch.empty_like(act).uniform_(-0.999, 0.999, generator=torch.Generator().manual_seed(0))
        assert dist.log_prob(act.clamp(-0.999, 0.999)).mean() > dist.log_prob(uniform).mean() + 0.3

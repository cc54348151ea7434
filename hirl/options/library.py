"""OptionLibrary: the frozen intention-conditioned policy pi(a|s,i) with its posterior and metadata.

On disk, a directory::

    library.json   format, env id and kwargs, spaces, intention space, generator, policy kwargs,
                   skill names, the discover config, metrics
    weights.pt     tensors only (policy, discriminator, posterior and, where the intention depends on the
                   state, the prior g(i|s)), loaded with weights_only=True
    history.json   what training logged (for the report)

Later stages (``hirl compose``, ``hirl evaluate``, ``hirl report``) load it with
:meth:`OptionLibrary.load`, which refuses a library whose spaces do not match the env it is given.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.sac.policies import SACPolicy

from hirl.checkpoint import atomic_write_bytes, load_checkpoint, read_json_meta, save_checkpoint
from hirl.envs import make_env
from hirl.errors import CheckpointError, ConfigError
from hirl.options.intention import IntentionSpace
from hirl.options.networks import Discriminator, IntentionPosterior
from hirl.options.policies import policy_class_of, policy_kwargs_of, sb3_policy_kwargs
from hirl.spaces import describe_space, space_from_description, space_str, spaces_match

FORMAT_VERSION = 1
WEIGHTS_KIND = "hirl-option-library"


def build_policy(generator: str, obs_space: gym.spaces.Box, act_space: gym.spaces.Box,
                 policy_kwargs: dict[str, Any]) -> BasePolicy:
    """An untrained SB3 policy of the generator's class (weights are loaded separately)."""
    kw = sb3_policy_kwargs(policy_kwargs)
    if generator in ("ppo", "trpo"):
        cls = policy_class_of(policy_kwargs)
        return cls(obs_space, act_space, lambda _: 0.0, **kw)
    if generator == "sac":
        return SACPolicy(obs_space, act_space, lambda _: 0.0, **kw)
    raise CheckpointError(f"unknown generator {generator!r} in option library")


def library_dir(directory: str | os.PathLike[str]) -> Path:
    """The option library a user names by ``directory``: the directory itself, or its ``library/`` where
    ``directory`` is a ``hirl discover`` output (``--out``) holding one."""
    d = Path(directory)
    return d / "library" if (d / "library" / "library.json").exists() else d


class OptionLibrary:
    """A library of K options (one per intention) over one env."""

    def __init__(self, *, env_id: str, env_kwargs: dict[str, Any], intention: IntentionSpace, generator: str,
                 policy_kwargs: dict[str, Any], policy: BasePolicy, discriminator: Discriminator,
                 posterior: IntentionPosterior, observation_space: gym.spaces.Box, action_space: gym.spaces.Box,
                 skill_names: tuple[str, ...], config: dict[str, Any], metrics: dict[str, Any] | None = None,
                 history: dict[str, Any] | None = None, path: str | None = None, prior: Any = None,
                 termination: float = 0.0):
        self.env_id, self.env_kwargs, self.intention = env_id, dict(env_kwargs), intention
        self.generator, self.policy_kwargs = generator, dict(policy_kwargs)
        self.policy, self.discriminator, self.posterior = policy, discriminator, posterior
        self.observation_space, self.action_space = observation_space, action_space
        self.skill_names = tuple(skill_names)
        self.config = dict(config)
        self.metrics = dict(metrics or {})
        self.history = dict(history or {})
        self.path = path
        self.prior = prior
        """g(i|s), an :class:`~hirl.options.prior.IntentionPrior` (None: the paper's uniform p(i))."""
        self.termination = float(termination)
        """An option ends where g(its intention | s) drops below this (with a prior)."""
        self.freeze()

    # -- construction ----------------------------------------------------------------------------------
    @classmethod
    def from_trainer(cls, gan: Any) -> OptionLibrary:
        obs_space = gan.space.augment(gan.env_observation_space)
        pk = policy_kwargs_of(gan.config, gan.obs_dim, gan.space)
        policy = build_policy(gan.config.generator, obs_space, gan.env_action_space, pk)
        policy.load_state_dict(gan.learner.policy.state_dict())
        disc = Discriminator(gan.obs_dim, gan.act_dim, gan.config.disc_hidden)
        disc.load_state_dict(gan.adversary.discriminator.state_dict())
        post = IntentionPosterior(gan.obs_dim, gan.act_dim, hidden=gan.config.posterior_hidden,
                                  num_intentions=gan.adversary.posterior.num_intentions,
                                  continuous_dim=gan.adversary.posterior.continuous_dim)
        post.load_state_dict(gan.adversary.posterior.state_dict())
        prior = None
        if gan.prior is not None:
            from hirl.options.prior import IntentionPrior

            prior = IntentionPrior(gan.obs_dim, gan.space.num_intentions, gan.prior.hidden)
            prior.load_state_dict(gan.prior.state_dict())
        return cls(prior=prior, termination=gan.config.termination if prior is not None else 0.0,
                   env_id=gan.env_id, env_kwargs=gan.env_kwargs, intention=gan.space, generator=gan.config.generator,
                   policy_kwargs=pk, policy=policy, discriminator=disc, posterior=post,
                   observation_space=gan.env_observation_space, action_space=gan.env_action_space,
                   skill_names=gan.demos.skill_names,
                   config={**gan.config.to_dict(), "segment": gan.config.segment_mode,
                           # where the demos are, from anywhere, and what they held (evaluate checks both)
                           "demos": os.path.abspath(gan.demos.path) if gan.demos.path != "<memory>" else None,
                           "demos_sha256": gan.demos.sha256()},
                   history={**gan.history.to_dict(), "wall_time": gan.wall_time,
                            "env_steps": int(gan.learner.num_timesteps), "segment_stats": gan.segment_stats})

    def freeze(self) -> None:
        """Options are frozen: no gradients, eval mode."""
        for net in (self.policy, self.discriminator, self.posterior, *([self.prior] if self.prior is not None else [])):
            net.eval()
            for p in net.parameters():
                p.requires_grad_(False)

    # -- use ---------------------------------------------------------------------------------------------
    @property
    def num_options(self) -> int:
        return self.intention.num_intentions if self.intention.categorical else 0

    def policy_obs(self, obs: np.ndarray, code: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float32)
        code = np.asarray(code, dtype=np.float32)
        if obs.ndim == 2 and code.ndim == 1:
            code = np.broadcast_to(code, (len(obs), len(code)))
        return np.concatenate([obs, code], axis=-1)

    def act(self, obs: np.ndarray, intention: int | float | np.ndarray, *, deterministic: bool = True) -> np.ndarray:
        """The option's action for env observation(s) ``obs`` under ``intention`` (index or value)."""
        code = self.intention.encode(intention)
        action, _ = self.policy.predict(self.policy_obs(obs, code), deterministic=deterministic)
        return np.asarray(action)

    def act_codes(self, obs: np.ndarray, codes: np.ndarray, *, deterministic: bool = True) -> np.ndarray:
        """Batched: one code per row of ``obs``."""
        action, _ = self.policy.predict(self.policy_obs(obs, codes), deterministic=deterministic)
        return np.asarray(action)

    def make_env(self, **env_kwargs: Any) -> gym.Env:
        """The library's env (its recorded kwargs, overridable), unwrapped by intentions. An env id or kwargs
        this machine's hirl does not know are a :class:`CheckpointError` naming the library's file."""
        where = Path(self.path) / "library.json" if self.path else "the option library"
        try:
            env = make_env(self.env_id, **{**self.env_kwargs, **env_kwargs})
        except ConfigError as exc:
            raise CheckpointError(f"{where}: its env cannot be made here ({exc})") from None
        for what, mine, its in (("observation", self.observation_space, env.observation_space),
                                ("action", self.action_space, env.action_space)):
            if getattr(mine, "shape", None) != getattr(its, "shape", None):
                env.close()
                raise CheckpointError(f"{where}: the options were trained on {what} space {mine}, but its env "
                                      f"({self.env_id} {json.dumps(self.env_kwargs)}) has {its}; fix env_id / "
                                      "env_kwargs there or re-train with `hirl discover`")
        return env

    def prior_probs(self, obs: np.ndarray) -> np.ndarray:
        """g(.|s) for env observation(s) ``obs`` (uniform for a library without a prior)."""
        obs = np.asarray(obs, dtype=np.float32)
        if self.prior is None:
            k = max(1, self.num_options)
            return np.full((*obs.shape[:-1], k), 1.0 / k)
        return self.prior.probs(obs)

    def segment(self, obs: np.ndarray, actions: np.ndarray, episode: np.ndarray | None = None,
                *, switch_cost: float | None = None) -> np.ndarray:
        """The intention of each demo pair: argmax p(i|s,a) per pair (``episode`` None, the paper's measure);
        with ``episode`` ids, one intention per episode (the most likely under sum_t log p(i|s_t,a_t)), or with
        ``switch_cost`` a Viterbi path per episode that pays that many nats per switch."""
        from hirl.options.segmentation import episode_bounds, viterbi

        with torch.no_grad():
            o, a = torch.as_tensor(obs, dtype=torch.float32), torch.as_tensor(actions, dtype=torch.float32)
            logits = torch.log_softmax(self.posterior(o, a), -1).numpy()
        if episode is None:
            return logits.argmax(-1)
        labels = np.empty(len(logits), np.int64)
        for s, e in episode_bounds(np.asarray(episode)):
            labels[s:e] = (viterbi(logits[s:e], switch_cost) if switch_cost is not None
                           else int(logits[s:e].sum(0).argmax()))
        return labels

    def check_env(self, env: gym.Env) -> None:
        """Refuse an env whose spaces differ from the library's, naming both."""
        for what, mine, theirs in (("observation", self.observation_space, env.observation_space),
                                   ("action", self.action_space, env.action_space)):
            if not spaces_match(describe_space(mine), theirs):
                raise CheckpointError(
                    f"option library {self.path or ''} was trained on {self.env_id} with {what} space "
                    f"{space_str(describe_space(mine))}, but this env has {theirs}; "
                    "use options discovered on this env")

    # -- disk --------------------------------------------------------------------------------------------
    def meta(self) -> dict[str, Any]:
        return {
            "format": FORMAT_VERSION, "kind": WEIGHTS_KIND, "env_id": self.env_id, "env_kwargs": self.env_kwargs,
            "intention": self.intention.to_dict(), "generator": self.generator, "policy_kwargs": self.policy_kwargs,
            "observation_space": describe_space(self.observation_space),
            "action_space": describe_space(self.action_space), "skill_names": list(self.skill_names),
            "config": self.config, "metrics": self.metrics,
            "prior": None if self.prior is None else {**self.prior.spec(), "termination": self.termination},
        }

    def save(self, directory: str | os.PathLike[str]) -> Path:
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        weights = {"policy": self.policy.state_dict(), "discriminator": self.discriminator.state_dict(),
                   "posterior": self.posterior.state_dict()}
        if self.prior is not None:
            weights["prior"] = self.prior.state_dict()
        save_checkpoint(d / "weights.pt", weights, kind=WEIGHTS_KIND)
        atomic_write_bytes(d / "history.json", json.dumps(self.history).encode())
        atomic_write_bytes(d / "library.json", json.dumps(self.meta(), indent=1).encode())
        self.path = str(d)
        return d

    def save_metrics(self, metrics: dict[str, Any]) -> None:
        self.metrics = dict(metrics)
        if self.path:
            atomic_write_bytes(Path(self.path) / "library.json", json.dumps(self.meta(), indent=1).encode())

    @classmethod
    def load(cls, directory: str | os.PathLike[str], env: gym.Env | None = None) -> OptionLibrary:
        d = Path(directory)
        meta_path = d / "library.json"
        meta = read_json_meta(meta_path, kind=WEIGHTS_KIND, version=FORMAT_VERSION, what="option library",
                              missing=f"{d}: not an option library (no library.json); make one with `hirl discover`")
        try:
            for key, kind in (("env_id", str), ("env_kwargs", dict), ("intention", dict), ("generator", str),
                              ("policy_kwargs", dict), ("observation_space", dict), ("action_space", dict),
                              ("skill_names", list), ("config", dict)):
                if key == "env_kwargs" and key not in meta:
                    continue
                if not isinstance(meta[key], kind):
                    raise TypeError(f"{key!r} must be a JSON {kind.__name__}, got {type(meta[key]).__name__}")
            if meta["generator"] not in ("ppo", "trpo", "sac"):
                raise ValueError(f"'generator' must be ppo, trpo or sac, got {meta['generator']!r}")
            intention = IntentionSpace(**meta["intention"])
            obs_space = space_from_description(meta["observation_space"])
            act_space = space_from_description(meta["action_space"])
            cfg = meta["config"]
            generator = meta["generator"]
            pk = meta["policy_kwargs"]
            skill_names = tuple(meta["skill_names"])
            prior_meta = meta.get("prior")
            if prior_meta is not None:
                from hirl.options.prior import IntentionPrior

                prior = IntentionPrior(int(prior_meta["obs_dim"]), int(prior_meta["num_intentions"]),
                                       tuple(int(h) for h in prior_meta["hidden"]))
                termination = float(prior_meta["termination"])
            else:
                prior, termination = None, 0.0
        except (KeyError, TypeError, ValueError) as exc:
            raise CheckpointError(f"{meta_path}: missing or malformed field ({exc})") from None
        w = load_checkpoint(d / "weights.pt", kind=WEIGHTS_KIND)
        pol_space = intention.augment(obs_space)
        obs_dim, act_dim = int(obs_space.shape[0]), int(act_space.shape[0])
        policy = build_policy(generator, pol_space, act_space, pk)
        disc = Discriminator(obs_dim, act_dim, tuple(cfg.get("disc_hidden", (64, 64))))
        post = IntentionPosterior(obs_dim, act_dim, hidden=tuple(cfg.get("posterior_hidden", (64, 64))),
                                  num_intentions=intention.num_intentions if intention.categorical else 0,
                                  continuous_dim=intention.continuous_dim)
        try:
            policy.load_state_dict(w["policy"])
            disc.load_state_dict(w["discriminator"])
            post.load_state_dict(w["posterior"])
            if prior is not None:
                prior.load_state_dict(w["prior"])
        except (RuntimeError, KeyError) as exc:
            raise CheckpointError(f"{d / 'weights.pt'}: weights do not match library.json ({exc})") from None
        history: dict[str, Any] = {}
        if (d / "history.json").exists():
            try:
                history = json.loads((d / "history.json").read_text())
            except ValueError:
                history = {}
        lib = cls(env_id=meta["env_id"], env_kwargs=meta.get("env_kwargs", {}), intention=intention,
                  generator=generator, policy_kwargs=pk, policy=policy, discriminator=disc, posterior=post,
                  observation_space=obs_space, action_space=act_space, skill_names=skill_names, config=cfg,
                  metrics=meta.get("metrics", {}), history=history, path=str(d), prior=prior,
                  termination=termination)
        if env is not None:
            lib.check_env(env)
        return lib

    def state_fingerprint(self) -> float:
        """Sum of all policy parameters (a cheap test that frozen weights never change)."""
        with torch.no_grad():
            return float(sum(p.double().sum() for p in self.policy.parameters()))

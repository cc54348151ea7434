"""The small discover configs several test files train with (a helper module, not a test file)."""

from __future__ import annotations

from hirl.config import DiscoverConfig

TINY_BC_STEPS = 300
"""The warm start's steps at the tests' tiny budgets (the default's 3,000 are for real budgets)."""


def loop_config(tmp_path, demos, **kw) -> DiscoverConfig:
    """The paper's loop at a tiny budget, in ``tmp_path / "run"`` (the BC term and the state prior have their
    own tests)."""
    base = dict(demos=demos, out=tmp_path / "run", steps=2048, n_steps=256, batch_size=64, progress=False,
                eval_episodes=0, checkpoint_every=1024, learning_starts=256, disc_every=128, buffer_size=5000,
                bc_coef=0.0, prior="uniform", bc_steps=0)
    return DiscoverConfig(**{**base, **kw})


def default_config(tmp_path, demos, **kw) -> DiscoverConfig:
    """Every default at a tiny budget, in ``tmp_path`` (the warm start's steps scaled down with the env steps)."""
    base = {"demos": demos, "out": tmp_path, "steps": 1024, "n_steps": 256, "batch_size": 64, "progress": False,
            "eval_episodes": 0, "bc_steps": TINY_BC_STEPS}
    return DiscoverConfig(**{**base, **kw})

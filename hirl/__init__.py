"""hirl: hierarchical imitation learning over options discovered from unlabelled demonstrations.

The public names load on first use (``import hirl`` stays light: it registers the envs)::

    from hirl import IntentionGAN, OptionLibrary, Agent, compose, score, load_demos
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

import hirl.envs  # noqa: F401  (registers the hirl/ gymnasium ids)

__version__ = "0.1.0"

_EXPORTS = {
    "IntentionGAN": "hirl.options.trainer", "OptionLibrary": "hirl.options.library",
    "infer_intentions": "hirl.options.segmentation", "Agent": "hirl.agent", "compose": "hirl.hierarchy",
    "score": "hirl.evaluate", "load_demos": "hirl.demos", "collect_demos": "hirl.collect",
    "write_demos": "hirl.demos", "DiscoverConfig": "hirl.config", "ComposeConfig": "hirl.config",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'hirl' has no attribute {name!r}")

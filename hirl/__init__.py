"""hirl: hierarchical imitation learning over options discovered from unlabelled demonstrations."""

from __future__ import annotations

import hirl.envs  # noqa: F401  (registers the hirl/ gymnasium ids)

__version__ = "0.1.0"

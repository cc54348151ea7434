"""The discovery stage: the intention GAN, its networks, the E-step and the option library."""

from __future__ import annotations

from hirl.options.library import OptionLibrary
from hirl.options.segmentation import Segmentation, infer_intentions
from hirl.options.trainer import IntentionGAN

__all__ = ["IntentionGAN", "OptionLibrary", "Segmentation", "infer_intentions"]

"""Stereo data: datasets in their standard layouts and sample transforms."""
from . import datasets, transforms
from .datasets import *  # noqa: F401,F403  (public names listed in datasets.__all__)
from .transforms import *  # noqa: F401,F403  (public names listed in transforms.__all__)

__all__ = [*datasets.__all__, *transforms.__all__]
from . import synthetic
from .synthetic import SyntheticStereo, generate_pair

__all__ += ["SyntheticStereo", "generate_pair"]

"""Loaders for recorded datasets; each returns the types of visnav.sensors and visnav.trajectory."""

from visnav.datasets.mrclam import MrclamSequence, available_robots, load_mrclam
from visnav.datasets.paths import data_root, dataset_dir

__all__ = ["MrclamSequence", "available_robots", "data_root", "dataset_dir", "load_mrclam"]

"""Loaders for recorded datasets. Each returns the types of :mod:`visnav.sensors` and :mod:`visnav.trajectory`."""

from visnav.datasets.paths import data_root, dataset_dir

__all__ = ["data_root", "dataset_dir"]

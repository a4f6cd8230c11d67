"""Datasets: typed features, modalities, and splits read from robomimic-layout HDF5 (whole files or filter
keys) or LeRobot datasets, validated with clear errors."""

from mil_tune.data.dataset import Dataset, check_held_out, load_dataset, load_extra_split
from mil_tune.data.hdf5 import Demo, write_split
from mil_tune.data.spec import DataConfig, Feature, Hdf5Source, Kind, LeRobotSource, Modality, SplitSource, infer_kind
from mil_tune.data.split import Split

__all__ = ["DataConfig", "Dataset", "Demo", "Feature", "Hdf5Source", "Kind", "LeRobotSource", "Modality", "Split",
           "SplitSource", "check_held_out", "infer_kind", "load_dataset", "load_extra_split",
           "write_split"]

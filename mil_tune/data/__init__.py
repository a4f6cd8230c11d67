"""Datasets: typed features, modalities, and robomimic-layout HDF5 splits validated with clear errors."""

from mil_tune.data.hdf5 import Dataset, Demo, Split, load_dataset, write_split
from mil_tune.data.spec import DataConfig, Feature, Kind, Modality, infer_kind

__all__ = ["DataConfig", "Dataset", "Demo", "Feature", "Kind", "Modality", "Split", "infer_kind", "load_dataset",
           "write_split"]

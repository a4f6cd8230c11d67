"""Datasets: the modality spec (YAML) and robomimic-layout HDF5 splits, validated with clear errors."""

from mil_tune.data.hdf5 import Dataset, Demo, Split, load_dataset, write_split
from mil_tune.data.spec import (
    DataConfig,
    Feature,
    Kind,
    Mask,
    Modality,
    ValidationSpec,
    infer_kind,
    mask_dict,
    mask_str,
    parse_mask,
)

__all__ = [
    "DataConfig",
    "Dataset",
    "Demo",
    "Feature",
    "Kind",
    "Mask",
    "Modality",
    "Split",
    "ValidationSpec",
    "infer_kind",
    "load_dataset",
    "mask_dict",
    "mask_str",
    "parse_mask",
    "write_split",
]

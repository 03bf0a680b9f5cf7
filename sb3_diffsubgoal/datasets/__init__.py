"""Observation-only goal-reaching datasets: format, sources, loading (ours and foreign layouts), generation and summaries."""

from sb3_diffsubgoal.datasets.cache import cached_dataset_path
from sb3_diffsubgoal.datasets.corruptions import corrupt
from sb3_diffsubgoal.datasets.format import DatasetError, ObservationDataset
from sb3_diffsubgoal.datasets.formats.minari import export_to_minari, find_minari_dataset, minari_root
from sb3_diffsubgoal.datasets.generate import dataset_env_kwargs, generate_dataset, supported_env_ids
from sb3_diffsubgoal.datasets.loading import LoadOptions, detect_format, load_dataset
from sb3_diffsubgoal.datasets.sources import (
    DatasetSource,
    check_dataset_source,
    is_generated_source,
    load_dataset_source,
    resolve_dataset_source,
)
from sb3_diffsubgoal.datasets.summary import summarize_dataset

__all__ = [
    "DatasetError",
    "DatasetSource",
    "LoadOptions",
    "ObservationDataset",
    "cached_dataset_path",
    "check_dataset_source",
    "corrupt",
    "dataset_env_kwargs",
    "detect_format",
    "export_to_minari",
    "find_minari_dataset",
    "generate_dataset",
    "is_generated_source",
    "load_dataset",
    "load_dataset_source",
    "minari_root",
    "resolve_dataset_source",
    "summarize_dataset",
    "supported_env_ids",
]

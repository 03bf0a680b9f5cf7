"""Observation-only goal-reaching datasets: format, loading (ours and foreign layouts), generation and summaries."""

from sb3_diffsubgoal.datasets.cache import cached_dataset_path, is_generated_source, resolve_dataset_source
from sb3_diffsubgoal.datasets.format import DatasetError, ObservationDataset, load_dataset, summarize_dataset
from sb3_diffsubgoal.datasets.generate import generate_dataset, supported_env_ids
from sb3_diffsubgoal.datasets.loaders import LoadOptions, export_to_minari, find_minari_dataset, minari_root

__all__ = [
    "DatasetError",
    "LoadOptions",
    "ObservationDataset",
    "cached_dataset_path",
    "export_to_minari",
    "find_minari_dataset",
    "generate_dataset",
    "is_generated_source",
    "load_dataset",
    "minari_root",
    "resolve_dataset_source",
    "summarize_dataset",
    "supported_env_ids",
]

"""Observation-only goal-reaching datasets: format, loading, generation and summaries."""

from sb3_diffsubgoal.datasets.format import DatasetError, ObservationDataset, load_dataset, summarize_dataset
from sb3_diffsubgoal.datasets.generate import generate_dataset, supported_env_ids

__all__ = ["DatasetError", "ObservationDataset", "generate_dataset", "load_dataset", "summarize_dataset", "supported_env_ids"]

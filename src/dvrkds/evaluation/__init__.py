"""Metrics, the paper's tables, plots and the speed benchmark."""

from dvrkds.evaluation.metrics import geodesic_deg, summarize, trajectory_metrics, with_reduction

__all__ = ["geodesic_deg", "summarize", "trajectory_metrics", "with_reduction"]

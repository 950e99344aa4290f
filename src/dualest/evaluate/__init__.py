"""Scoring estimates: metrics (:mod:`.metrics`) and the per-parameter result rows (:mod:`.scoring`)."""

from . import metrics
from .scoring import ReferenceStats, estimate_errors, reconstruct, reference_stats, state_errors, summarize

__all__ = ["ReferenceStats", "estimate_errors", "metrics", "reconstruct", "reference_stats", "state_errors", "summarize"]

"""Offline simulation analysis: lap loop, drift detection, lap metrics."""

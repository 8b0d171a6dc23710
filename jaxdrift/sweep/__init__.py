"""Sweeps: grids, batched runs and the result store."""

"""Figures. Each function takes data (and optionally an Axes) and returns its artists."""

"""The ground floor: atomic files and datasets, folder locks, the compilation-cache folder,
and study identities. Nothing here imports any other part of jaxdrift, so every layer
above (sweeps, bounds, reports) may store through it without importing the others."""

"""Tracks: TFI grids, the pattern strategies, the baselines, iso-scallop rings, regions and rest
passes. Every generator takes what it needs of the analysis and returns a ``Toolpath``."""

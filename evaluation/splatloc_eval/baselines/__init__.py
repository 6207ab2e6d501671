"""Baselines evaluated beside our map on the same scene and test frames."""

"""Latency/memory and accuracy benchmarks, baselines and the end-to-end demo."""

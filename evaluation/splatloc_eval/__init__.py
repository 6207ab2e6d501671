"""Evaluation: accuracy (splatloc-eval), latency and memory (splatloc-bench),
baselines and the end-to-end demo (splatloc-demo).

Developer benchmarks are standalone scripts in ``benchmarks/`` beside this package.
"""

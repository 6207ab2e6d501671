"""Console-script entry points of the evaluation: light launchers that say which extra
to install (one line, exit 2) before any heavy import (:mod:`splatloc_rt.cli_support`).
"""

from splatloc_rt.cli_support import launch

evaluate = launch("splatloc-eval", "eval", "splatloc_eval.evaluate:main")
bench = launch("splatloc-bench", "eval", "splatloc_eval.bench_localize:main")
demo = launch("splatloc-demo", "all", "splatloc_eval.demo:main")

"""Console-script entry points of the trainer: light launchers that say which extra
to install (one line, exit 2) before any heavy import (:mod:`splatloc_rt.cli_support`).
"""

from splatloc_rt.cli_support import launch

synth = launch("splatloc-synth", "train", "splatloc_train.synth.cli:main")
train = launch("splatloc-train", "train", "splatloc_train.cli:main")

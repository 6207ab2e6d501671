"""Console-script entry point of the exporter (see :mod:`splatloc_rt.cli_support`)."""

from splatloc_rt.cli_support import launch

export = launch("splatloc-export", "export", "splatloc_export.cli:main")

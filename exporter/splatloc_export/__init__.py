"""SplatLoc exporter: workspace -> one validated .slmap map file."""

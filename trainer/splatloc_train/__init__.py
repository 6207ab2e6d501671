"""SplatLoc mapping: datasets, scene generator, features, fusion, Gaussians, field."""

"""2D features: ALIKED dense maps from the published weights, and keypoint selection
shared by mapping and the exported query extractor."""

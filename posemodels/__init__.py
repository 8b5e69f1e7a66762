"""Point-cloud 6D pose models (PointPoseNet, G2L-Net, FS-Net), their data pipeline, detector and training."""

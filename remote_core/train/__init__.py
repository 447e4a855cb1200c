"""Training: pair datasets, the pose-network training loop, DDP helpers, flow training."""

"""Synthetic stacked-brick scenes: configuration, stacks, cameras, the scene sampler."""

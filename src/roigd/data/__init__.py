"""Data-set readers, splits, augmentations and torch datasets."""

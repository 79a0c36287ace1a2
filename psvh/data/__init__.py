"""Data: R2N2 on-disk layout reading, the embedded synthetic dataset, the data module."""

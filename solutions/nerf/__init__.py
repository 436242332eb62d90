"""Neural Radiance Fields, by hand, in PyTorch (modules 9 to 11)."""

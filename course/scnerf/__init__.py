"""The self-calibrating NeRF, by hand, in PyTorch (modules 12 and 13)."""

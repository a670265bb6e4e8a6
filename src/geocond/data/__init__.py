"""Demonstrations (LIBERO HDF5 layout), scripted expert, split manifest, per-frame cache."""

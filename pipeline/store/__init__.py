"""Stage 3: the versioned zarr store, its verification, the training dataset, HDF5 interchange."""

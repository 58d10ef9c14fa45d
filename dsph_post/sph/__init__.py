"""SPH kernels, neighbour search and SPH operators."""

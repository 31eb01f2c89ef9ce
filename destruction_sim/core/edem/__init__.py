"""EDEM core (Sect. 3.1, 4.1): state, numba kernels, simulation."""

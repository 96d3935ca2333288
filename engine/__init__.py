"""The fast side of the project: the model core compiled by numba (`engine.jit`), the compiled
closed-loop engine and the sweeps built on it. The core itself stays numpy/scipy only (it ships
inside the FMUs, where numba is absent); this package is where numba enters."""

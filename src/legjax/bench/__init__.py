"""`python -m legjax.bench`: legjax's speed side by side with a NumPy loop, solve_ivp and Numba."""

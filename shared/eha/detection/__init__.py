"""Fault detection (thesis ch. 4): fractal dimensions, wavelet statistics, DoF."""

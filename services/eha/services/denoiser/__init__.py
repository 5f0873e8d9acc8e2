"""The denoiser service: denoised pressures, velocity, acceleration and jerk per raw sample."""

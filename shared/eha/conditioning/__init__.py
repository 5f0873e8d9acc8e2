"""Signal conditioning (thesis ch. 3): wavelet denoising, filters, derivatives."""

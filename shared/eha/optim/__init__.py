"""Bounded derivative-free optimisation (thesis 5.2): modified Nelder-Mead."""

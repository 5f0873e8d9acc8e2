"""Velocity control (thesis ch. 2.5, 5): PID, FOPID, valve logic, fuzzy arbiter."""

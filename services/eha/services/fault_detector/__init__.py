"""Fault-detector service: Degree of Fault of the monitored signal (thesis 4.4, 5.4.2)."""

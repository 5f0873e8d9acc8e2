"""The controller service: velocity loop, operating modes and fault-tolerant arbitration."""

"""The tuner service: online FOPID tuning runs requested over Zenoh (no terminal needed)."""

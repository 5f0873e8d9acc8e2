"""The recorder service: writes rig streams into recording directories (eha.recording)."""

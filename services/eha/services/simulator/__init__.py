"""The plant simulator service: substitutes for the rig and its Raspberry Pi I/O bridge."""

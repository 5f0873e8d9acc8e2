"""The Raspberry Pi I/O bridge service: the rig's ADC, encoder, solenoids and motor behind the actuator keys."""

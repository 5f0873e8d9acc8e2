"""The dashboard service: a live web page of the rig (read-only unless started with --operator)."""

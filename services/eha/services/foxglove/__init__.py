"""The Foxglove bridge: rig streams, statuses and liveliness on a Foxglove WebSocket server."""

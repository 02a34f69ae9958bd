"""foxglove: the bus as Foxglove sees it, over Foxglove's WebSocket protocol."""

"""The firmware tasks, one per module (the logic of each; the node holds their CAN glue)."""

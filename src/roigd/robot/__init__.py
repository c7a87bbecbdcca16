"""roigd.robot."""

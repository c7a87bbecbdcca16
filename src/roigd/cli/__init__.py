"""roigd.cli."""

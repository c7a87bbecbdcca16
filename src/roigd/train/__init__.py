"""roigd.train."""

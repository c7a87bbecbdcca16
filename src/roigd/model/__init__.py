"""roigd.model."""

"""roigd.evaluation."""

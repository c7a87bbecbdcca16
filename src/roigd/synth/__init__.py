"""roigd.synth."""

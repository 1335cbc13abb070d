"""TODO analysis layer."""

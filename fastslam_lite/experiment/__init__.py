"""TODO experiment layer."""

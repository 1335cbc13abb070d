"""TODO slam layer."""

"""TODO study layer."""

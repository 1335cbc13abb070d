"""TODO model layer."""

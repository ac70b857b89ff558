"""nmpc."""

"""aliasing package."""

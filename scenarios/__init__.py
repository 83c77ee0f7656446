"""Declarative scenario files (``*.toml``): adding a variant is a new file, not new code."""

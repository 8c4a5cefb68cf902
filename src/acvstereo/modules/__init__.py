"""Building blocks, one paper concept per module."""

"""Code generated from a device map alone: the C header of its segments (more generators in later issues)."""

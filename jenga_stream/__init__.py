"""jenga-stream: pick the right brick from a stack, and know exactly where it is."""

__version__ = "0.1.0"

"""Python client for the Undriven motion service."""
from undriven.client import Client, Frame

__all__ = ["Client", "Frame"]

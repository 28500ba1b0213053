"""Python client for the Undriven motion service."""
from undriven.client import Client, Frame, ResumeEvent

__all__ = ["Client", "Frame", "ResumeEvent"]

"""Python client for the Undriven motion service."""
from undriven.client import Client, CrowdTick, Frame, ResumeEvent, decode_crowd_frames

__all__ = ["Client", "CrowdTick", "Frame", "ResumeEvent", "decode_crowd_frames"]

"""Python client for the Undriven motion service."""
import sys

try:
    import grpc  # noqa: F401  (the stubs need it; say where it is when it is not)
except ImportError as e:  # pragma: no cover - depends on the interpreter
    raise ImportError(
        f"undriven needs grpcio, which {sys.executable} cannot import ({e}). Debian's "
        "python3-grpcio and python3-protobuf (apt-get install python3-grpcio python3-protobuf) "
        "are for Debian's interpreter: run /usr/bin/python3, or make a venv from it with "
        "'/usr/bin/python3 -m venv --system-site-packages venv'.") from e

from undriven.client import Client, CrowdTick, Frame, ResumeEvent, decode_crowd_frames

__all__ = ["Client", "CrowdTick", "Frame", "ResumeEvent", "decode_crowd_frames"]

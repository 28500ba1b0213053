"""undriven-server on the shipped models, for the Python tests."""
import re
import subprocess
import tempfile
import time


class ShippedServer:
    """Starts the server on a free port serving `models` from `root`; `port` once listening.
    A context manager: SIGTERM on exit."""

    def __init__(self, server_bin, root, models="face"):
        self._log = tempfile.NamedTemporaryFile("w+")
        self._proc = subprocess.Popen(
            [server_bin, f"--model_root={root}", f"--models={models}", "--port=0",
             "--admin_port=-1", "--metrics_port=0", "--drain_seconds=0"],
            stdout=self._log, stderr=subprocess.STDOUT)
        self.port = None
        for _ in range(100):
            with open(self._log.name) as f:
                m = re.search(r"^listening on port (\d+)", f.read(), re.M)
            if m:
                self.port = int(m.group(1))
                break
            if self._proc.poll() is not None:
                break
            time.sleep(0.1)
        if self.port is None:
            self.stop()
            with open(self._log.name) as f:
                raise RuntimeError("server did not start:\n" + f.read())

    def stop(self):
        if self._proc.poll() is None:
            self._proc.terminate()
            self._proc.wait(timeout=20)
        self._log.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()

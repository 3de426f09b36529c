"""Rerun's web viewer served by a child process, for the live view and the screenshots."""

from __future__ import annotations

import socket
import subprocess
import time
import urllib.parse
from pathlib import Path

from tools.lib.browser import RERUN_BIN, end_group
from tools.lib.variants import free_port


class WebViewer:
    """Rerun's own web viewer and gRPC proxy on `bind`, as a child process, serving an .rrd or (none
    given) whatever a stream sends it; `url` opens the viewer on that data."""

    def __init__(self, rrd: Path | None = None, bind: str = "127.0.0.1", web_port: int = 0,
                 timeout_s: float = 20.0):
        host = "127.0.0.1" if bind in ("0.0.0.0", "::") else bind   # where this machine reaches it
        self.web_port, self.grpc_port = web_port or free_port(), free_port()
        self.proxy = f"rerun+http://{host}:{self.grpc_port}/proxy"
        self.url = f"http://{host}:{self.web_port}/?url={urllib.parse.quote(self.proxy, safe='')}"
        self.proc = subprocess.Popen(
            [str(RERUN_BIN), "--serve-web", "--bind", bind, "--web-viewer-port", str(self.web_port),
             "--port", str(self.grpc_port), *([str(rrd)] if rrd else ["--expect-data-soon"])],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        deadline = time.monotonic() + timeout_s
        while True:   # both listening: the data and the page
            try:
                for port in (self.grpc_port, self.web_port):
                    with socket.create_connection((host, port), 0.5):
                        pass
                return
            except OSError:
                if self.proc.poll() is not None or time.monotonic() > deadline:
                    end_group(self.proc)
                    raise RuntimeError(f"rerun --serve-web did not listen on {bind}:{self.grpc_port}") from None
                time.sleep(0.1)

    def close(self) -> None:
        end_group(self.proc)

    def __enter__(self) -> WebViewer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

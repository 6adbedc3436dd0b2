"""The Rerun web-viewer server as a child process bound to a loopback address only."""

from __future__ import annotations

import ipaddress
import os
import shutil
import socket
import subprocess
import time
import urllib.parse
from pathlib import Path

from tgsformer_core.errors import InputError

DEFAULT_GRPC_PORT = 9876
DEFAULT_WEB_PORT = 9090
_SERVER_START_TIMEOUT_S = 20.0


def loopback_host(host: str) -> str:
    """``host`` if it is a loopback address (``localhost`` -> ``127.0.0.1``); ValueError otherwise.

    The 'serve' sink exposes the whole recording without authentication, so it never binds a
    routable or wildcard address (``0.0.0.0``, ``::``)."""
    h = "127.0.0.1" if host == "localhost" else host
    try:
        ip = ipaddress.ip_address(h)
    except ValueError as e:
        raise InputError(f"host: expected a loopback IP such as 127.0.0.1, got {host!r}") from e
    if not ip.is_loopback:
        raise InputError(f"host: expected a loopback IP such as 127.0.0.1 (never 0.0.0.0), got {host!r}")
    return h


def _rerun_cli() -> str:
    """Path of the ``rerun`` viewer/server binary shipped with rerun-sdk."""
    env = os.environ.get("RERUN_CLI_PATH")
    if env:
        return env
    try:
        import rerun_cli

        p = Path(rerun_cli.__file__).with_name("rerun")
        if p.exists():
            return str(p)
    except ImportError:  # pragma: no cover - rerun-sdk always ships rerun_cli
        pass
    found = shutil.which("rerun")
    if not found:
        raise RuntimeError("sink='serve': cannot find the rerun binary (rerun_cli or PATH)")
    return found


class _ViewerServer:
    """A ``rerun --serve-web`` child process: gRPC proxy + web viewer, both bound to ``host``.

    rerun's in-process ``serve_web_viewer`` always binds 0.0.0.0, so the viewer runs as a child
    whose ``--bind`` covers both sockets; the recording connects to it as a gRPC client."""

    def __init__(self, host: str, grpc_port: int, web_port: int, memory_limit: str = "1GiB") -> None:
        self.host, self.grpc_port, self.web_port = host, grpc_port, web_port
        cmd = [
            _rerun_cli(),
            "--serve-web",
            "--bind", host,
            "--port", str(grpc_port),
            "--web-viewer-port", str(web_port),
            "--server-memory-limit", memory_limit,
        ]  # fmt: skip
        self.proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        self._wait_listening()

    @property
    def grpc_url(self) -> str:
        return f"rerun+http://{self.host}:{self.grpc_port}/proxy"

    @property
    def web_url(self) -> str:
        return f"http://{self.host}:{self.web_port}/?url={urllib.parse.quote(self.grpc_url, safe='')}"

    def _wait_listening(self) -> None:
        deadline = time.monotonic() + _SERVER_START_TIMEOUT_S
        while True:
            if self.proc.poll() is not None:
                raise RuntimeError(f"sink='serve': rerun server exited with code {self.proc.returncode} (port {self.grpc_port} or {self.web_port} in use?)")
            try:
                with socket.create_connection((self.host, self.grpc_port), timeout=0.2):
                    return
            except OSError:
                if time.monotonic() > deadline:
                    self.stop()
                    raise RuntimeError(
                        f"sink='serve': rerun server not listening on {self.host}:{self.grpc_port} after {_SERVER_START_TIMEOUT_S:.0f} s"
                    ) from None
                time.sleep(0.05)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5.0)

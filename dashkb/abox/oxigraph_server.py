"""A local Oxigraph SPARQL server (``oxigraph serve``) on a loopback port, for a
:class:`~dashkb.abox.store.RemoteStore` to talk to: the tests' server and a robot's own."""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

from dashkb.abox.store import RemoteStore
from dashkb.errors import StoreError

__all__ = ["OxigraphServer", "free_loopback_port", "oxigraph_binary"]


def oxigraph_binary() -> str | None:
    """The ``oxigraph`` server command: beside this Python (a venv's ``bin``), else on PATH, else None."""
    here = Path(sys.executable).parent / ("oxigraph.exe" if os.name == "nt" else "oxigraph")
    if here.is_file() and os.access(here, os.X_OK):
        return str(here)
    return shutil.which("oxigraph")


def free_loopback_port() -> int:
    """A TCP port free on 127.0.0.1 right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class OxigraphServer:
    """An ``oxigraph serve`` process on a loopback port, as a context manager.

    Args:
        location: folder for the server's data (None: in memory).
        host: the address to bind; loopback by default.
        port: the port (None: a free one).
        binary: the ``oxigraph`` command (default :func:`oxigraph_binary`).
        startup_timeout: [s] to wait for the server to answer.

    Usage::

        with OxigraphServer(tmp_dir) as server:
            kb = KnowledgeBase("robot-1", store=RemoteStore(server.url))
    """

    def __init__(self, location: str | os.PathLike | None = None, *, host: str = "127.0.0.1",
                 port: int | None = None, binary: str | None = None, startup_timeout: float = 30.0):
        self.binary = binary or oxigraph_binary()
        if self.binary is None:
            raise StoreError("the `oxigraph` command is not installed (pip install oxigraph)")
        self.location = None if location is None else Path(location)
        self.host = host
        self.port = int(port) if port is not None else free_loopback_port()
        self.startup_timeout = float(startup_timeout)
        self.process: subprocess.Popen | None = None
        self._log = None

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}"

    def start(self) -> OxigraphServer:
        import tempfile

        cmd = [self.binary, "serve", "--bind", f"{self.host}:{self.port}"]
        if self.location is not None:
            self.location.mkdir(parents=True, exist_ok=True)
            cmd[2:2] = ["--location", str(self.location)]
        self._log = tempfile.TemporaryFile()
        self.process = subprocess.Popen(cmd, stdout=self._log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        deadline = time.monotonic() + self.startup_timeout
        probe = RemoteStore(self.url, timeout=2.0)
        while True:
            if self.process.poll() is not None:
                raise StoreError(f"oxigraph serve exited with code {self.process.returncode}: {self._read_log()}")
            try:
                probe.ping()
                return self
            except StoreError:
                if time.monotonic() > deadline:
                    self.stop()
                    raise StoreError(f"oxigraph serve did not answer on {self.url} within "
                                     f"{self.startup_timeout:.0f} s: {self._read_log()}") from None
                time.sleep(0.05)

    def _read_log(self) -> str:
        if self._log is None:
            return ""
        self._log.seek(0)
        return self._log.read().decode("utf-8", "replace").strip()[-2000:]

    def stop(self) -> None:
        p, self.process = self.process, None
        if p is not None and p.poll() is None:
            p.terminate()
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=10)
        if self._log is not None:
            self._log.close()
            self._log = None

    def __enter__(self) -> OxigraphServer:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

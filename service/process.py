"""``apg rsu`` as a child process on loopback, and free ports: what the demo, the
benchmarks and the tests share to start a real daemon beside them."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from typing import Any

import httpx

__all__ = ["RsuProcess", "free_port", "port_free"]


def port_free(port: int, host: str = "127.0.0.1") -> bool:
    """Whether nothing listens on ``host:port`` (TCP)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError:
            return False
        return True


def free_port(host: str = "127.0.0.1") -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


class RsuProcess:
    """``apg rsu`` as a child process on loopback (Zenoh only, or Zenoh and Redis)."""

    def __init__(
        self,
        rsu_id: str,
        *,
        http_port: int,
        zenoh_port: int,
        redis_url: str | None = None,
        extra: Sequence[str] = (),
        zenoh_scheme: str = "tcp",
        insecure: bool = True,
        token: str | None = None,
    ) -> None:
        """``zenoh_scheme`` ``tls`` listens with TLS (give the files in ``extra``);
        ``insecure`` passes ``--insecure`` (loopback without credentials: for the
        benchmarks and tests; with ``False`` ``extra`` must give every credential);
        ``token``: a read token this object's own requests carry (with a token file)."""
        self.rsu_id = rsu_id
        self.http_port = http_port
        self.zenoh_endpoint = f"{zenoh_scheme}/127.0.0.1:{zenoh_port}"
        self.url = f"http://127.0.0.1:{http_port}"
        self._cmd = [sys.executable, "-m", "apg", "rsu", "--rsu-id", rsu_id,
                     "--zenoh-listen", self.zenoh_endpoint, "--redis-url", redis_url or "none",
                     "--http-port", str(http_port), "--log-interval-s", "10",
                     *(["--insecure"] if insecure else []), *extra]  # fmt: skip
        self.headers = {"authorization": f"Bearer {token}"} if token else {}
        self.log = tempfile.TemporaryFile()  # its log: a pipe nobody reads could fill up
        self.proc: subprocess.Popen[bytes] | None = None

    def start(self) -> None:
        env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
        self.proc = subprocess.Popen(self._cmd, stdout=subprocess.DEVNULL, stderr=self.log, env=env)

    def log_tail(self, chars: int = 2000) -> str:
        self.log.seek(0)
        return self.log.read().decode(errors="replace")[-chars:]

    def wait_ready(self, timeout_s: float = 180.0) -> None:
        """Until ``/v1/health`` answers with a tick run (the solver warmed up first)."""
        assert self.proc is not None
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(
                    f"apg rsu exited ({self.proc.returncode}): {self.log_tail(1500)}"
                )
            with contextlib.suppress(httpx.HTTPError):
                got = httpx.get(self.url + "/v1/health", headers=self.headers, timeout=1.0)
                if got.json()["tick"] >= 1:
                    return
            time.sleep(0.2)  # polling a child process's readiness, with a deadline
        raise RuntimeError(f"apg rsu did not come up within {timeout_s:.0f} s")

    def health(self) -> dict[str, Any]:
        got = httpx.get(self.url + "/v1/health", headers=self.headers, timeout=5.0)
        result: dict[str, Any] = got.json()
        return result

    def stop(self, timeout_s: float = 15.0) -> int | None:
        """SIGTERM, then SIGKILL after ``timeout_s``; the exit code."""
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        return self.proc.returncode

    def close(self) -> None:
        self.stop()
        self.log.close()

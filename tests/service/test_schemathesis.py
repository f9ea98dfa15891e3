"""schemathesis over the RSU's own OpenAPI document, against a real ``apg rsu``: every
operation with requests generated from the spec, valid and not, and every response
checked — no 5xx, every status code and content type documented, every body matching
its schema.  Two of its checks are left out, on purpose: a batch of bad states is a
200 that lists each rejected item (``negative_data_rejection`` wants a 4xx), and a
state the schema allows can still be refused by the registry (off the map, stale:
``positive_data_acceptance`` wants a 2xx)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from service.auth import new_token
from service.process import RsuProcess
from tests.net import free_port, new_rsu_id


@pytest.mark.parametrize("tokens", [False, True], ids=["open", "with-tokens"])
def test_schemathesis_finds_no_server_error_and_nothing_undocumented(
    tmp_path: Path, tokens: bool
) -> None:
    """Open, and with a token file (schemathesis then sends an admin token, and also
    checks that a request without it, or with a wrong one, is refused)."""
    extra: list[str] = []
    header: list[str] = []
    if tokens:
        made = new_token("fuzzer", ["admin"])
        (tmp_path / "tokens.json").write_text(json.dumps({"tokens": [made["entry"]]}))
        extra = ["--http-tokens-file", str(tmp_path / "tokens.json")]
        header = ["--header", f"Authorization: Bearer {made['token']}"]
    rsu = RsuProcess(new_rsu_id(), http_port=free_port(), zenoh_port=free_port(), extra=extra)
    rsu.start()
    try:
        rsu.wait_ready()
        run = subprocess.run(
            [str(Path(sys.executable).parent / "schemathesis"), "--no-color", "run",
             f"{rsu.url}/openapi.json", "--checks", "all",
             "--exclude-checks", "negative_data_rejection,positive_data_acceptance",
             "--max-examples", "60", "--generation-deterministic", *header],
            capture_output=True, text=True, timeout=300, cwd=tmp_path,
        )  # fmt: skip
        alive = rsu.proc is not None and rsu.proc.poll() is None
    finally:
        code = rsu.stop()
        log = rsu.log_tail(2000)
        rsu.close()
    assert run.returncode == 0, run.stdout[-4000:]
    assert "passed" in run.stdout and "failed" not in run.stdout.split("Test cases:")[-1]
    assert alive and code == 0, log

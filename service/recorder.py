"""``apg rsu --record FILE``: every tick as one line of JSON, for the page's replay.

The recorder is a sink of the tick beside the buses and the WebSocket hub (it gets the
same encoded plan, from its own outbox, so a slow disk never holds up the tick).  The
file is JSON lines, ``apg-recording/1``:

* a header: ``{"format": "apg-recording/1", "source": "apg rsu", "rsu_id": ...,
  "started": UNIX time, "intersection": the map as GET /v1/intersection gives it}``;
* one frame per tick: ``{"t": the plan's time, "vehicles": [each vehicle as
  GET /v1/vehicles gives it], "plan": the plan as WS /v1/ws gives it}``.

``apg experiment replay --recording FILE`` writes the same format from a simulated
run (its frames without plans).  The file stops growing at ``--record-max-mb`` (a
warning, counted once); the RSU goes on.
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path
from typing import Any

from service import signing
from service.registry import Registry
from solver.geometry import IntersectionMap

__all__ = ["FORMAT", "Recorder"]

log = logging.getLogger("apg.recorder")

FORMAT = "apg-recording/1"


class Recorder:
    """A sink that appends each tick's frame to ``path`` (see the module's text)."""

    name = "record"

    def __init__(self, path: str | Path, registry: Registry, imap: IntersectionMap,
                 rsu_id: str, *, max_bytes: int) -> None:  # fmt: skip
        self.path = Path(path)
        self.registry = registry
        self.max_bytes = max_bytes
        self.frames = 0
        self.full = False
        self._file = self.path.open("w", encoding="utf-8")
        header = {"format": FORMAT, "source": "apg rsu", "rsu_id": rsu_id,
                  "started": time.time(), "intersection": imap.to_dict()}  # fmt: skip
        self._write(json.dumps(header))

    def _write(self, line: str) -> None:
        self._file.write(line + "\n")
        self._file.flush()

    async def publish_advisory(self, vehicle_id: str, payload: bytes) -> None:
        return None  # the plan holds every advisory

    async def publish_plan(self, payload: bytes) -> None:
        if self.full or self._file.closed:
            return
        from service.routes.vehicles import VehicleView

        plan: Any = json.loads(signing.unwrap(payload, None, 1 << 24))
        views = [VehicleView.of(self.registry, tr).model_dump(mode="json")
                 for tr in self.registry.vehicles()]  # fmt: skip
        line = json.dumps({"t": plan.get("t"), "vehicles": views, "plan": plan})
        if self._file.tell() + len(line) + 1 > self.max_bytes:
            self.full = True
            log.warning("recording %s is full (%g MB, %d frames): no more frames",
                        self.path, self.max_bytes / 1e6, self.frames)  # fmt: skip
            return
        self._write(line)
        self.frames += 1

    def close(self) -> None:
        self._file.close()

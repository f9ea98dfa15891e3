"""``apg bench signing``: what a signature costs per message, against decoding it.

One vehicle state (as the fleet sends it) and one advisory (as the RSU sends it):
the time to decode the plain message (the baseline, what every state costs anyway),
to sign it, and to check a signed one (:func:`service.signing.verify`: split, decode
the header, check the canonical base64, verify) and then decode it.  Each figure is
the median and p99 over ``rounds`` rounds of ``batch`` calls, timed per call; the
ratios are to the plain decode in the same run.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from clients.wire import state_message
from service import messages as msg
from service import signing
from solver.geometry import default_map

__all__ = ["bench_signing", "format_table"]


def _time(fn: Callable[[], Any], rounds: int, batch: int) -> dict[str, float]:
    per_call = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        for _ in range(batch):
            fn()
        per_call.append((time.perf_counter() - t0) / batch * 1e6)
    arr = np.asarray(per_call)
    return {"median_us": float(np.median(arr)), "p99_us": float(np.percentile(arr, 99))}


def bench_signing(rounds: int = 200, batch: int = 50) -> dict[str, Any]:
    imap = default_map()
    key = signing.new_key("cav-1")
    signer = signing.Signer.from_jwk(key)
    keys = signing.KeySet.of([signing.public_jwk(key)])
    state = msg.encode(state_message(imap, "cav-1", "cav", 0, 40.0, 8.0, 0.0, 1))
    advisory = msg.encode(msg.Advisory(rsu_id="rsu1", vehicle_id="cav-1", tick=1, t=time.time(),
                                       acceleration=0.5, target_speed=8.0,
                                       planned_s=[4.0 * k for k in range(1, 17)],
                                       planned_v=[8.0] * 16, dt=0.5,
                                       valid_until=time.time() + 0.5, mode="optimal"))  # fmt: skip
    out: dict[str, Any] = {"rounds": rounds, "batch": batch, "messages": []}
    cases: list[tuple[str, bytes, type[msg.VehicleState] | type[msg.Advisory]]] = [
        ("state", state, msg.VehicleState), ("advisory", advisory, msg.Advisory)]  # fmt: skip
    for name, raw, model in cases:
        signed = signer.sign(raw)

        def decode(raw: bytes = raw, model: Any = model) -> Any:
            return model.model_validate_json(raw)

        def sign_it(raw: bytes = raw) -> bytes:
            return signer.sign(raw)

        def check_it(signed: bytes = signed, model: Any = model) -> Any:
            return model.model_validate_json(signing.verify(signed, keys)[1])

        plain = _time(decode, rounds, batch)
        sign = _time(sign_it, rounds, batch)
        check = _time(check_it, rounds, batch)
        out["messages"].append({
            "message": name, "bytes": len(raw), "signed_bytes": len(signed),
            "decode": plain, "sign": sign, "verify_and_decode": check,
            "sign_ratio": sign["median_us"] / plain["median_us"],
            "verify_ratio": check["median_us"] / plain["median_us"],
        })  # fmt: skip
    return out


def format_table(doc: dict[str, Any]) -> str:
    lines = [
        f"apg bench signing: {doc['rounds']} rounds of {doc['batch']} calls, per call",
        "",
        "| message | bytes (signed) | decode median / p99 us | sign median / p99 us "
        "| verify + decode median / p99 us | sign / decode | verify+decode / decode |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for m in doc["messages"]:
        d, s, v = m["decode"], m["sign"], m["verify_and_decode"]
        lines.append(
            f"| {m['message']} | {m['bytes']} ({m['signed_bytes']}) "
            f"| {d['median_us']:.1f} / {d['p99_us']:.1f} "
            f"| {s['median_us']:.1f} / {s['p99_us']:.1f} "
            f"| {v['median_us']:.1f} / {v['p99_us']:.1f} | x{m['sign_ratio']:.1f} "
            f"| x{m['verify_ratio']:.1f} |"
        )
    return "\n".join(lines) + "\n"

"""``apg bench fuzz``: hostile messages over Zenoh, Redis and HTTP while vehicles drive.

An ``apg rsu`` process starts on loopback (Zenoh, Redis when one answers, HTTP); a
virtual fleet drives seeded scenarios against it over Zenoh, one after another, first
alone (the baseline) and then again, case for case, while a second process sends
hostile messages at a fixed rate over all three transports:

* random bytes, truncated JSON, JSON that is not an object, huge JSON (20 KB to 1 MB),
  NaN and Infinity, absurd values (1e30 m, 1e9 m/s), unknown kinds and approaches,
  ids too long or not ASCII, other schema versions;
* well-formed states of 10,000 distinct ids outside the cooperation zone (tracked, not
  planned: they fill the registry to its cap), then each again with an older ``seq``;
* states dated an hour ahead or behind; a flood under one id, standing still, sent
  back to back over Zenoh in one burst (its rate limit, however slowly the rest goes);
* the real vehicles' ids put on other vehicles' Zenoh keys (``wrong_sender``).

The hostile process runs at the lowest CPU priority, standing for senders on other
hosts.  What it checks and reports: the RSU never crashes (alive throughout, exit 0 on
SIGTERM); no tick overruns while the hostile messages flow; every message is accounted
for (the transports' received counts against accepted, rejected by reason, dropped);
the RSU's memory (its resident set, and its planner worker's) sampled each second; and
the real vehicles' outcomes under attack against the baseline, case for case
(cleared, collisions, mean delay, the advisories they got and how many were fallbacks),
with the baseline run twice: a fleet in real time is not deterministic, and the
difference between two runs alone is the yardstick for the difference under attack.

Spoofing a real vehicle on its own Zenoh key, or on the single Redis stream, is not in
the mix: only authentication tells that sender apart (docs/service.md, "Bad input").
"""

from __future__ import annotations

import asyncio
import json
import math
import multiprocessing as mp
import os
import random
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import httpx

from clients.fleet import Fleet
from clients.scenario import sample_scenario
from clients.wire import state_message
from service import keys
from service.bus.zenoh import ZenohLink, make_config
from service.process import RsuProcess, free_port
from solver.geometry import IntersectionMap, default_map

__all__ = ["KINDS", "bench_fuzz", "format_table", "hostile_messages", "plot_doc"]

KINDS = ("bytes", "truncated", "not_object", "huge", "nan", "absurd", "unknown_kind",
         "bad_id", "version", "ghost", "ghost_replay", "time", "flood", "wrong_sender")  # fmt: skip
"""The kinds of hostile message, in the order of the module docstring."""
WEIGHTS = (1, 1, 1, 1, 1, 1, 1, 1, 1, 5, 2, 1, 3, 1)
"""How often each kind is drawn: ghosts the most, so that they fill the registry, and
the flood enough to pass its rate limit."""

GHOST_IDS = 10_000
HOSTILE_NICE = 19  # the hostile process's niceness: it stands for senders on other hosts


@dataclass(frozen=True)
class Message:
    """One hostile message: its transport (zenoh, redis or http), the Zenoh key's
    vehicle id, its kind, and its payload, rendered when it is sent (:meth:`render`) so
    that a well-formed one is dated then."""

    transport: str
    key: str
    kind: str
    raw: bytes | None = None  # sent as it is
    doc: Any = None  # else this, as JSON...
    t_offset: float | None = 0.0  # ...with t = the time of sending + this (None: as is)

    def render(self, now: float) -> bytes:
        if self.raw is not None:
            return self.raw
        doc = self.doc
        if isinstance(doc, dict) and self.t_offset is not None:
            doc = {**doc, "t": now + self.t_offset}
        return json.dumps(doc, allow_nan=True).encode()

    def items(self) -> int:
        """How many states the RSU will count it as: an HTTP array is a batch."""
        if self.transport == "http" and isinstance(self.doc, list) and self.raw is None:
            return len(self.doc)
        return 1


def _good(
    imap: IntersectionMap, rng: random.Random, vid: str, seq: int, t: float
) -> dict[str, Any]:
    """A well-formed state of ``vid`` outside every cooperation zone: before it, slow
    enough that the registry's extrapolation does not carry it in before it goes stale
    (1 s), or past it."""
    path = imap.paths[rng.randrange(len(imap.paths))]
    lo, hi = imap.cooperation_zone_m(path.index)
    if rng.random() < 0.5:
        s, v = rng.uniform(0.0, lo - 5.0), rng.uniform(0.0, 3.0)
    else:
        s, v = rng.uniform(hi + 1.0, path.length_m), rng.uniform(0.0, 12.0)
    state = state_message(imap, vid, rng.choice(("cav", "hdv", "chdv")), path.index, s, v,
                          0.0, seq, t)  # fmt: skip
    return state.model_dump(mode="json")


def hostile_messages(
    n: int, seed: int, imap: IntersectionMap, real_ids: list[str], now: float
) -> list[Message]:
    """``n`` hostile messages, each of a kind drawn by :data:`WEIGHTS` and a transport
    (60 % Zenoh, 35 % Redis, 5 % HTTP; a real vehicle's id on another key goes by
    Zenoh, the one transport that vouches for its sender; the flood by Zenoh too, all
    together where its first message fell, so that it goes as one burst)."""
    rng = random.Random(seed)
    out: list[Message] = []
    ghost = 0
    replays: list[dict[str, Any]] = []
    # one vehicle standing still (plausible), far too chatty: its rate limit
    flood = {**_good(imap, rng, "flood", 1, now), "v": 0.0, "a": 0.0}
    for k in range(n):
        kind = rng.choices(KINDS, WEIGHTS)[0]
        transport = rng.choices(("zenoh", "redis", "http"), (0.60, 0.35, 0.05))[0]
        key = f"fz{rng.randrange(1000)}"
        doc: Any = _good(imap, rng, key, rng.randrange(1, 10**6), now)
        raw: bytes | None = None
        t_offset: float | None = 0.0
        if kind == "ghost_replay" and not replays:
            kind = "ghost"
        if kind == "bytes":
            raw = rng.randbytes(rng.randrange(1, 300))
        elif kind == "truncated":
            text = json.dumps(doc).encode()
            raw = text[: rng.randrange(1, len(text) - 1)]
        elif kind == "not_object":
            doc = rng.choice([[1, 2], "state", 42, None, True])
        elif kind == "huge":
            doc["pad"] = "x" * rng.choice((20_000, 200_000, 1_000_000))
        elif kind == "nan":
            field = rng.choice(("x", "v", "t"))
            doc[field] = rng.choice((math.nan, math.inf, -math.inf))
            t_offset = None if field == "t" else 0.0
        elif kind == "absurd":
            doc.update(rng.choice(({"x": 1e30}, {"v": 1e9}, {"seq": -5}, {"a": 1e6},
                                   {"heading": 1e12}, {"lane": 10**9})))  # fmt: skip
        elif kind == "unknown_kind":
            doc.update(rng.choice(({"kind": "truck"}, {"entry": "Q"}, {"exit": 7})))
        elif kind == "bad_id":
            doc["vehicle_id"] = rng.choice(("v" * 64, "véhicule", "a/b", "**", "", "x:y", "🚗"))
        elif kind == "version":
            doc["schema_version"] = rng.choice((0, 2, 99, "1"))
        elif kind == "ghost":
            key = f"g{ghost % GHOST_IDS:05d}"
            ghost += 1
            doc = _good(imap, rng, key, 10 + ghost // GHOST_IDS, now)
            replays.append({**doc, "seq": 1})
        elif kind == "ghost_replay":
            doc = replays.pop(rng.randrange(len(replays)))
            key = doc["vehicle_id"]
        elif kind == "time":
            t_offset = rng.choice((-3600.0, 3600.0, 1e12, -1e9))
        elif kind == "flood":
            key = "flood"
            doc = {**flood, "seq": k + 1}
            transport = "zenoh"
        elif kind == "wrong_sender":
            doc["vehicle_id"] = rng.choice(real_ids)
            transport = "zenoh"
        out.append(Message(transport, key, kind, raw, doc, t_offset))
    floods = [m for m in out if m.kind == "flood"]
    if floods:  # one burst, in seq order, where the first of them was drawn
        at = out.index(floods[0])
        rest = [m for m in out if m.kind != "flood"]
        out = rest[:at] + floods + rest[at:]
    return out


# --- the hostile process --------------------------------------------------------------


def _pace(k: int, rate_hz: float, start: float, stop: threading.Event) -> bool:
    """Sleep until message ``k`` is due at ``rate_hz``; False once told to stop."""
    delay = start + k / rate_hz - time.monotonic()
    if delay > 0:
        return not stop.wait(delay)
    return not stop.is_set()


def _send_zenoh(msgs: list[Message], rsu_id: str, endpoint: str, rate: float, stop: threading.Event,
                sent: dict[str, int]) -> None:  # fmt: skip
    import zenoh

    session = zenoh.open(make_config("peer", [], [endpoint]))
    time.sleep(1.0)  # routes to the RSU's subscriber
    start = time.monotonic()
    try:
        for k, m in enumerate(msgs):
            if m.kind == "flood":  # back to back: a burst whatever the pacing does
                if stop.is_set():
                    break
            elif not _pace(k, rate, start, stop):
                break
            session.put(f"apg/{rsu_id}/state/{m.key}", m.render(time.time()))
            sent["zenoh"] += 1
    finally:
        session.close()


def _send_redis(msgs: list[Message], rsu_id: str, url: str, rate: float, stop: threading.Event,
                sent: dict[str, int]) -> None:  # fmt: skip
    import redis

    client = redis.Redis.from_url(url)
    stream = keys.redis_state_stream(rsu_id)
    start = time.monotonic()
    try:
        for k0 in range(0, len(msgs), 20):
            if not _pace(k0, rate, start, stop):
                break
            pipe = client.pipeline(transaction=False)
            chunk = msgs[k0 : k0 + 20]
            now = time.time()
            for m in chunk:
                pipe.xadd(stream, {b"data": m.render(now)}, maxlen=100_000, approximate=True)
            pipe.execute()
            sent["redis"] += len(chunk)
    finally:
        client.close()


def _send_http(msgs: list[Message], url: str, rate: float, stop: threading.Event,
               sent: dict[str, int], codes: dict[str, int]) -> None:  # fmt: skip
    start = time.monotonic()
    with httpx.Client(base_url=url, timeout=10.0) as http:
        for k, m in enumerate(msgs):
            if not _pace(k, rate, start, stop):
                break
            try:
                code = http.post(
                    "/v1/states",
                    content=m.render(time.time()),
                    headers={"content-type": "application/json"},
                ).status_code
            except httpx.HTTPError as exc:
                code = type(exc).__name__  # type: ignore[assignment]
            codes[str(code)] = codes.get(str(code), 0) + 1
            sent["http"] += 1
            sent["http_items"] += m.items()


def _hostile_main(conn: Any, spec: dict[str, Any]) -> None:
    """The hostile process: every message of ``spec``, paced per transport, then the
    counts sent down ``conn``.  It runs at niceness ``spec["nice"]`` (:data:`HOSTILE_NICE`): it
    stands for senders on other hosts, and on a machine of two cores it would otherwise
    take the RSU's planner's core (the RSU's host is the RSU's)."""
    os.nice(spec["nice"])
    imap = default_map()
    msgs = hostile_messages(spec["messages"], spec["seed"], imap, spec["real_ids"], time.time())
    by: dict[str, list[Message]] = {"zenoh": [], "redis": [], "http": []}
    for m in msgs:
        if m.transport == "redis" and spec["redis_url"] is None:
            m = replace(m, transport="zenoh")
        by[m.transport].append(m)
    share = {k: len(v) / max(len(msgs), 1) for k, v in by.items()}
    sent = {**dict.fromkeys(by, 0), "http_items": 0}
    codes: dict[str, int] = {}
    kinds = {t: {k: sum(m.kind == k for m in v) for k in KINDS} for t, v in by.items()}
    stop = threading.Event()
    rate = spec["rate_hz"]
    threads = [threading.Thread(target=_send_zenoh, args=(by["zenoh"], spec["rsu_id"],
                                spec["zenoh"], rate * share["zenoh"], stop, sent))]  # fmt: skip
    if by["redis"]:
        threads.append(
            threading.Thread(
                target=_send_redis,
                args=(
                    by["redis"],
                    spec["rsu_id"],
                    spec["redis_url"],
                    rate * share["redis"],
                    stop,
                    sent,
                ),
            )
        )
    if by["http"]:
        threads.append(
            threading.Thread(
                target=_send_http,
                args=(by["http"], spec["http"], max(rate * share["http"], 1.0), stop, sent, codes),
            )
        )
    started = time.monotonic()
    for t in threads:
        t.start()
    for t in threads:
        t.join(spec["timeout_s"])
    stop.set()
    conn.send({"sent": sent, "http_codes": codes, "kinds": kinds,
               "seconds": time.monotonic() - started})  # fmt: skip
    conn.close()


# --- the fleet and the measurements ---------------------------------------------------


def _rss_mb(pid: int) -> float:
    """Resident set of ``pid`` [MB] (Linux /proc), 0 once it is gone."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    return 0.0


def _children(pid: int) -> list[int]:
    """The children of ``pid``, from every thread of it (the planner's worker is
    started from a thread)."""
    out: list[int] = []
    try:
        for task in os.listdir(f"/proc/{pid}/task"):
            with open(f"/proc/{pid}/task/{task}/children") as f:
                out += [int(x) for x in f.read().split()]
    except OSError:
        pass
    return out


@dataclass
class _Case:
    seed: int
    vehicles: int
    cleared: int
    collisions: int
    mean_delay_s: float | None
    advisories: int
    fallback_advisories: int
    own_fallbacks: int
    rejected_advisories: int


async def _drive(imap: IntersectionMap, endpoint: str, rsu_id: str, seed: int, n: int,
                 duration_s: float) -> _Case:  # fmt: skip
    link = ZenohLink(rsu_id, connect=[endpoint])
    fleet = Fleet(imap, sample_scenario(imap, seed, n, penetration=1.0), link, seed=seed,
                  duration_s=duration_s)  # fmt: skip
    await link.start()
    try:
        result = await fleet.run()
    finally:
        await link.close()
    s = fleet.summary(result)
    return _Case(seed, s.vehicles, s.cleared, s.collisions, s.mean_delay_s,
                 s.advisories_received, s.fallback_advisories, s.fallbacks,
                 s.rejected_advisories)  # fmt: skip


def _health(url: str) -> dict[str, Any]:
    doc: dict[str, Any] = httpx.get(url + "/v1/health", timeout=5.0).json()
    return doc


def bench_fuzz(
    messages: int,
    *,
    vehicles: int = 16,
    cases: int = 3,
    rate_hz: float = 1500.0,
    seed: int = 0,
    redis_url: str | None = None,
    case_s: float = 60.0,
    progress: Callable[[str], None] | None = None,
    again_pass: bool = True,
    hostile_nice: int = HOSTILE_NICE,
) -> dict[str, Any]:
    """Run the benchmark (see the module docstring); one JSON-able document.
    ``again_pass=False`` leaves out the second baseline pass (a test that only pairs each
    case alone with it under attack); ``hostile_nice``: the hostile process's niceness
    (see :func:`_hostile_main`)."""
    say = progress or (lambda _: None)
    imap = default_map()
    rsu_id = f"fuzz{os.getpid()}"
    rsu = RsuProcess(rsu_id, http_port=free_port(), zenoh_port=free_port(), redis_url=redis_url)
    seeds = [seed + k for k in range(cases)]
    rss: list[dict[str, float]] = []
    stop_sampling = threading.Event()
    t_start = time.monotonic()

    def sample() -> None:
        while not stop_sampling.wait(1.0):
            assert rsu.proc is not None
            pid = rsu.proc.pid
            rss.append({"t_s": time.monotonic() - t_start, "rsu_mb": _rss_mb(pid),
                        "worker_mb": sum(_rss_mb(c) for c in _children(pid))})  # fmt: skip

    def drive_all(label: str) -> list[_Case]:
        out = []
        for k, s in enumerate(seeds):
            say(f"{label}: case {k + 1}/{len(seeds)}")
            out.append(asyncio.run(_drive(imap, rsu.zenoh_endpoint, rsu_id, s, vehicles, case_s)))
        return out

    rsu.start()
    sampler = threading.Thread(target=sample, daemon=True)
    try:
        say("starting apg rsu")
        rsu.wait_ready()
        sampler.start()
        start = _health(rsu.url)
        baseline = drive_all("baseline")
        # what real time alone changes between runs
        again = drive_all("baseline again") if again_pass else []
        before = _health(rsu.url)
        real_ids = sorted(
            {
                v.vehicle_id
                for s in seeds
                for v in sample_scenario(imap, s, vehicles, penetration=1.0).vehicles
            }
        )
        timeout_s = 3 * messages / rate_hz + 60
        spec = {"messages": messages, "seed": seed, "real_ids": real_ids, "rsu_id": rsu_id,
                "zenoh": rsu.zenoh_endpoint, "redis_url": redis_url, "http": rsu.url,
                "rate_hz": rate_hz, "timeout_s": timeout_s, "nice": hostile_nice}  # fmt: skip
        ours, theirs = mp.get_context("spawn").Pipe()
        hostile = mp.get_context("spawn").Process(target=_hostile_main, args=(theirs, spec))
        hostile.start()
        attacked: list[_Case] = []
        while hostile.is_alive() or not attacked:
            attacked += drive_all("under attack")
            if len(attacked) > 10 * cases:
                break
        # the report, or a clear error: a hostile process that died without one would
        # leave recv() waiting for ever (this process holds the pipe's other end too)
        if not ours.poll(timeout_s + 30.0):  # the hostile's own timeout, and 30 s
            hostile.join(5)
            raise RuntimeError(f"the hostile process sent no report (exit code {hostile.exitcode})")
        report = ours.recv()
        hostile.join(30)
        time.sleep(1.5)  # the last messages through the inbox
        after = _health(rsu.url)
        alive = rsu.proc is not None and rsu.proc.poll() is None
    finally:
        stop_sampling.set()
        code = rsu.stop()
        log = rsu.log_tail(3000)
        rsu.close()
    doc = _document(
        messages,
        vehicles,
        rate_hz,
        seeds,
        baseline,
        attacked,
        before,
        after,
        report,
        rss,
        alive,
        code,
        log,
    )
    doc["again"] = [vars(c) for c in again]
    for p, a in zip(doc["paired"], again, strict=again_pass):
        p["alone_again"] = {"cleared": a.cleared, "collisions": a.collisions,
                            "mean_delay_s": a.mean_delay_s,
                            "fallback_advisories": a.fallback_advisories}  # fmt: skip  # fmt: skip
    doc["baseline_fallback_causes"] = {k: v - start["fallback_causes"].get(k, 0)
                                       for k, v in before["fallback_causes"].items()
                                       if v != start["fallback_causes"].get(k, 0)}  # fmt: skip
    # the same figures over the two baseline passes, for comparison
    doc["baseline_ticks"] = {k: before[k] - start[k]
                             for k in ("tick", "overruns", "late_ticks", "long_ticks")}  # fmt: skip
    return doc


def _document(messages: int, vehicles: int, rate_hz: float, seeds: list[int],
              baseline: list[_Case], attacked: list[_Case], before: dict[str, Any],
              after: dict[str, Any], report: dict[str, Any], rss: list[dict[str, float]],
              alive: bool, code: int | None, log: str) -> dict[str, Any]:  # fmt: skip
    def delta(field: str) -> Any:
        a, b = after[field], before[field]
        if isinstance(a, dict):
            return {k: a.get(k, 0) - b.get(k, 0) for k in sorted(set(a) | set(b))
                    if a.get(k, 0) != b.get(k, 0)}  # fmt: skip
        return a - b

    rejects = delta("rejects")
    received = {name: after["bus"][name]["states_received"] - before["bus"][name]["states_received"]
                for name in after["bus"]}  # fmt: skip
    dropped = delta("states_dropped")
    accepted = delta("states_accepted")
    http_items = report["sent"]["http_items"]
    offered = sum(v for k, v in report["sent"].items() if k != "http_items")
    # every state that reached a transport (and every HTTP body) was taken, refused, or
    # dropped by a full inbox: nothing vanished
    accounted = accepted + sum(rejects.values()) + dropped
    reached = sum(received.values()) + http_items
    pair = list(zip(baseline, attacked[: len(baseline)], strict=True))
    warm = [r for r in rss if r["t_s"] > 5.0] or rss
    return {
        "messages": messages, "offered": offered, "sent": report["sent"],
        "kinds": report["kinds"], "rate_hz": rate_hz, "seconds": report["seconds"],
        "vehicles": vehicles, "seeds": seeds,
        "rsu_alive": alive, "exit_code": code,
        "overruns": delta("overruns"), "late_ticks": delta("late_ticks"),
        "fallback_causes": delta("fallback_causes"),
        "long_ticks": delta("long_ticks"), "ticks": delta("tick"),
        "received": received, "accepted": accepted, "rejects": rejects, "dropped": dropped,
        "reached": reached, "accounted": accounted, "http_codes": report["http_codes"],
        "quarantined": after["quarantined"], "evicted": delta("evicted"),
        "rss_mb": rss,
        "rss_peak_mb": max((r["rsu_mb"] + r["worker_mb"] for r in warm), default=0.0),
        "rss_first_mb": (warm[0]["rsu_mb"] + warm[0]["worker_mb"]) if warm else 0.0,
        "rss_last_mb": (warm[-1]["rsu_mb"] + warm[-1]["worker_mb"]) if warm else 0.0,
        "baseline": [vars(c) for c in baseline], "attacked": [vars(c) for c in attacked],
        "paired": [{"seed": b.seed, "cleared": (b.cleared, a.cleared),
                    "collisions": (b.collisions, a.collisions),
                    "mean_delay_s": (b.mean_delay_s, a.mean_delay_s),
                    "fallback_advisories": (b.fallback_advisories, a.fallback_advisories)}
                   for b, a in pair],
        "log_tail": log if code != 0 or not alive else "",
    }  # fmt: skip


def format_table(doc: dict[str, Any]) -> str:
    """The run as a few Markdown tables."""
    lines = [
        f"{doc['offered']:,} hostile messages in {doc['seconds']:.0f} s "
        f"({', '.join(f'{k} {v:,}' for k, v in doc['sent'].items() if k != 'http_items')}) "
        "while "
        f"{doc['vehicles']} vehicles drove; RSU alive: {doc['rsu_alive']}, exit code "
        f"{doc['exit_code']}; overruns {doc['overruns']}, late ticks {doc['late_ticks']}, "
        f"long ticks {doc['long_ticks']} over {doc['ticks']} ticks"
        + (
            " (the two passes alone: {overruns}, {late_ticks}, {long_ticks} over {tick})".format(
                **doc["baseline_ticks"]
            )
            if "baseline_ticks" in doc
            else ""
        )
        + ".",
        "",
        f"Accounted for: {doc['accounted']:,} of {doc['reached']:,} that reached a transport "
        f"(accepted {doc['accepted']:,}, dropped by a full inbox {doc['dropped']:,}); "
        f"HTTP status codes {doc['http_codes']}.",
        "",
        "| reject reason | count |",
        "|---|---:|",
        *(f"| {k} | {v:,} |" for k, v in sorted(doc["rejects"].items())),
        "",
        f"Memory (RSU + worker, after warm-up): first {doc['rss_first_mb']:.0f} MB, peak "
        f"{doc['rss_peak_mb']:.0f} MB, last {doc['rss_last_mb']:.0f} MB.",
        "",
        "Each case alone, " + ("alone again, " if doc["again"] else "") + "and under attack:",
        "",
        "| case | cleared | collisions | mean delay [s] | fallback advisories |",
        "|---|---|---|---|---|",
    ]
    for p in doc["paired"]:
        again = p.get("alone_again")
        cols = []
        for field, fmt in (("cleared", "{}"), ("collisions", "{}"),
                           ("mean_delay_s", "{:.2f}"), ("fallback_advisories", "{}")):  # fmt: skip
            seq = [p[field][0], *([again[field]] if again else []), p[field][1]]
            cols.append(" / ".join("-" if x is None else fmt.format(x) for x in seq))
        lines.append(f"| {p['seed']} | " + " | ".join(cols) + " |")
    return "\n".join(lines) + "\n"


def plot_doc(doc: dict[str, Any], path: str) -> None:
    """Memory over the run, and the rejects by reason, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    t = [r["t_s"] for r in doc["rss_mb"]]
    ax1.plot(t, [r["rsu_mb"] for r in doc["rss_mb"]], label="RSU process")
    ax1.plot(t, [r["worker_mb"] for r in doc["rss_mb"]], label="planner worker")
    ax1.set(xlabel="time [s]", ylabel="resident set [MB]", title="Memory", ylim=(0, None))
    ax1.legend()
    reasons = sorted(doc["rejects"], key=doc["rejects"].get)
    ax2.barh(reasons, [doc["rejects"][r] for r in reasons])
    ax2.set(xlabel="messages", title=f"Rejected, by reason ({sum(doc['rejects'].values()):,})")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)

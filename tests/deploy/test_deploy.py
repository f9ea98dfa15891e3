"""The deployment files (deploy/, docs/deploy.md) hold together, checked without Docker.

The compose file is parsed with PyYAML, the router's configuration by the installed Zenoh
binding (the parser zenohd uses), the Dockerfile line by line.  The commands of the
services that run the project's image are checked against ``apg <subcommand> --help``.
"""

from __future__ import annotations

import argparse
import functools
import importlib.metadata
import json
import math
import pathlib
import re
import shlex
import subprocess
import sys
from typing import Any

import pytest
import yaml
import zenoh

from service.config import add_arguments, knobs, settings_from_args
from service.messages import Advisory, decode_state
from solver.geometry import load_map

ROOT = pathlib.Path(__file__).resolve().parents[2]
DEPLOY = ROOT / "deploy"
COMPOSE = DEPLOY / "docker-compose.yml"
DOCKERFILE = DEPLOY / "Dockerfile"
ROUTER_CONFIG = DEPLOY / "zenoh" / "router.json5"

SERVICES = ("zenoh", "redis", "rsu", "fleet", "obu")
APG_SERVICES = ("rsu", "fleet", "obu")
# An exact version: 1.10.2, 7.2.12-alpine, 3.11.14-slim-bookworm (no floating 7.2, 3-alpine).
EXACT_TAG = re.compile(r"^v?\d+\.\d+\.\d+(?:-[A-Za-z0-9.]+)*$")
# [ip:]host:container[/protocol]
PORT = re.compile(r"(?:(?P<ip>[\d.]+):)?(?P<host>\d+):(?P<ctr>\d+)(?:/(?P<p>tcp|udp))?")


@functools.cache
def _compose() -> dict[str, Any]:
    doc = yaml.safe_load(COMPOSE.read_text(encoding="utf-8"))
    assert isinstance(doc, dict)
    return doc


def _service(name: str) -> dict[str, Any]:
    service = _compose()["services"][name]
    assert isinstance(service, dict)
    return service


def _command(name: str) -> list[str]:
    command = _service(name)["command"]
    words = shlex.split(command) if isinstance(command, str) else [str(w) for w in command]
    assert words, f"{name}: empty command"
    return words


def _flag_values(words: list[str], flag: str) -> list[str]:
    """Every value given to ``flag`` (``--flag VALUE`` or ``--flag=VALUE``) in ``words``."""
    values = []
    for i, word in enumerate(words):
        if word == flag and i + 1 < len(words):
            values.append(words[i + 1])
        elif word.startswith(flag + "="):
            values.append(word.split("=", 1)[1])
    return values


def _one_flag(words: list[str], flag: str) -> str:
    values = _flag_values(words, flag)
    assert len(values) == 1, f"expected one {flag} in {words}, got {values}"
    return values[0]


def _environment(name: str) -> dict[str, str]:
    env = _service(name).get("environment") or {}
    if isinstance(env, list):
        env = dict(item.split("=", 1) if "=" in item else (item, "") for item in env)
    return {str(k): str(v) for k, v in env.items()}


def _published(name: str) -> list[tuple[str | None, int, int, str]]:
    """The service's published ports as (host ip, host port, container port, protocol)."""
    ports = []
    for entry in _service(name).get("ports", []):
        assert isinstance(entry, str), f"{name}: write ports as strings, got {entry!r}"
        match = PORT.fullmatch(entry)
        assert match is not None, f"{name}: unexpected port syntax {entry!r}"
        ports.append((match["ip"], int(match["host"]), int(match["ctr"]), match["p"] or "tcp"))
    return ports


@functools.cache
def _help(subcommand: str) -> str:
    out = subprocess.run(
        [sys.executable, "-m", "apg", subcommand, "--help"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, f"apg {subcommand} --help failed:\n{out.stderr}"
    return out.stdout


@functools.cache
def _subcommands() -> frozenset[str]:
    out = subprocess.run(
        [sys.executable, "-m", "apg", "--help"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    match = re.search(r"\{([a-z,-]+)\}", out.stdout)
    assert match is not None, out.stdout
    return frozenset(match[1].split(","))


def _in_image(path: str) -> pathlib.Path:
    """Where a path of the image's /app (WORKDIR, a copy of the repository's files) comes
    from in the repository."""
    assert path.startswith("/app/"), f"{path!r} is not under the image's /app"
    return ROOT / path.removeprefix("/app/")


def _dockerfile() -> list[tuple[str, str]]:
    """The Dockerfile's instructions as (INSTRUCTION, arguments), continuations joined."""
    text = re.sub(r"\\\n", " ", DOCKERFILE.read_text(encoding="utf-8"))
    rows = []
    for line in text.splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            instruction, _, args = line.partition(" ")
            rows.append((instruction.upper(), args.strip()))
    return rows


@functools.cache
def _router() -> zenoh.Config:
    return zenoh.Config.from_file(str(ROUTER_CONFIG))


def _router_json(key: str) -> Any:
    return json.loads(_router().get_json(key))


# --- compose: shape and images ---------------------------------------------------------


def test_compose_has_the_services_and_no_version_key() -> None:
    doc = _compose()
    assert "version" not in doc  # the compose specification dropped it
    assert set(doc["services"]) == set(SERVICES)


@pytest.mark.parametrize("name", SERVICES)
def test_every_image_is_pinned_to_an_exact_version(name: str) -> None:
    image = _service(name).get("image")
    assert isinstance(image, str), f"{name}: no image (a built one needs an explicit tag too)"
    repository, sep, tag = image.rpartition(":")
    assert sep and "/" not in tag, f"{name}: {image!r} has no tag"
    assert tag != "latest" and EXACT_TAG.match(tag), f"{name}: {image!r} is not an exact version"
    assert repository


def test_zenoh_router_is_the_version_of_the_installed_binding() -> None:
    image = _service("zenoh")["image"]
    assert image == f"eclipse/zenoh:{importlib.metadata.version('eclipse-zenoh')}"


def test_redis_is_7_2() -> None:
    assert re.fullmatch(r"redis:7\.2\.\d+-alpine", _service("redis")["image"])


def test_the_compose_files_redis_refuses_values_over_1_mb() -> None:
    """The compose file's redis-server arguments, given to a real redis-server: a state
    of 8 KB and a plan of 500 KB go in; a client sending a 2 MB value is cut off."""
    import redis as redis_py

    from tests.net import RedisServer, free_port, redis_server_executable

    command = _service("redis")["command"]
    assert command[0] == "redis-server"
    server = RedisServer(redis_server_executable(), free_port(), extra=command[1:])
    server.start()
    try:
        client = redis_py.Redis.from_url(server.url)
        assert client.config_get("proto-max-bulk-len") == {"proto-max-bulk-len": "1048576"}
        client.xadd("apg:t:state", {"data": b"s" * 8192})
        client.set("apg:t:plan", b"p" * 500_000)
        # the server refuses the length and drops such a client (which redis-py reports
        # as either, by who notices first)
        with pytest.raises((redis_py.ResponseError, redis_py.ConnectionError)):
            client.xadd("apg:t:state", {"data": b"x" * 2_000_000})
        client = redis_py.Redis.from_url(server.url)
        assert client.xlen("apg:t:state") == 1  # still up, and nothing was added
        client.close()
    finally:
        server.stop()


@pytest.mark.parametrize("name", APG_SERVICES)
def test_apg_services_build_the_project_image(name: str) -> None:
    service = _service(name)
    assert service["image"] == f"apg-rsu:{importlib.metadata.version('apg-rsu')}"
    build = service["build"]
    assert (DEPLOY / build["context"]).resolve() == ROOT
    assert (ROOT / build["dockerfile"]).resolve() == DOCKERFILE


# --- compose: commands against the real command line ------------------------------------


@pytest.mark.parametrize("name", APG_SERVICES)
def test_apg_command_is_a_real_subcommand_with_real_flags(name: str) -> None:
    words = _command(name)
    subcommand = words[0]
    assert subcommand in _subcommands(), f"{name}: apg has no subcommand {subcommand!r}"
    help_text = _help(subcommand)
    flags = [w.split("=", 1)[0] for w in words[1:] if w.startswith("--")]
    assert flags, f"{name}: no flags in {words}"
    for flag in flags:
        assert re.search(rf"(?<![\w-]){re.escape(flag)}(?![\w-])", help_text), (
            f"{name}: `apg {subcommand} --help` lists no {flag}"
        )


def test_rsu_command_and_environment_make_valid_settings(monkeypatch: pytest.MonkeyPatch) -> None:
    words = _command("rsu")
    assert words[0] == "rsu"
    for key, value in _environment("rsu").items():
        if key == "APG_MAP":
            value = str(_in_image(value))  # the image's copy of the repository's file
        monkeypatch.setenv(key, value)
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    settings = settings_from_args(parser.parse_args(words[1:]))
    assert settings.rsu_id == "rsu1"
    assert settings.zenoh.enabled and settings.zenoh.connect == ["tcp/zenoh:7447"]
    assert settings.redis.url == "redis://redis:6379/0"
    assert settings.http.host == "0.0.0.0"  # reachable through the published port
    # open, and saying so: it would not start otherwise
    assert settings.insecure and len(settings.open_ingresses()) == 3


def test_every_apg_environment_variable_is_a_setting() -> None:
    used = {
        key: name
        for name in _compose()["services"]
        for key in _environment(name)
        if key.startswith("APG_")
    }
    assert used, "the compose file sets no APG_* variable"
    variables = {knob.env for knob in knobs()}
    for key, name in used.items():
        assert key in variables, f"{name}: {key} is no setting of service/config.py"


def test_rsu_publishes_its_http_port() -> None:
    http_port = int(_one_flag(_command("rsu"), "--http-port"))
    published = _published("rsu")
    assert [(h, c, p) for _, h, c, p in published] == [(http_port, http_port, "tcp")]
    health = " ".join(_service("rsu")["healthcheck"]["test"])
    assert f"http://127.0.0.1:{http_port}/v1/health" in health
    assert "curl" not in health and "wget" not in health  # the slim image has neither


def test_clients_reach_the_rsu_at_its_http_port() -> None:
    http_port = int(_one_flag(_command("rsu"), "--http-port"))
    obu = _command("obu")
    if _one_flag(obu, "--via") == "ws":
        assert _one_flag(obu, "--url") == f"http://rsu:{http_port}"


def test_fleet_and_rsu_share_the_rsu_id_and_the_map() -> None:
    rsu_id = _one_flag(_command("rsu"), "--rsu-id")
    fleet = _command("fleet")
    assert _one_flag(fleet, "--rsu-id") == rsu_id
    assert _one_flag(fleet, "--leave-id") == "cav-real"  # the id docs/deploy.md gives a CAV
    rsu_map = _environment("rsu")["APG_MAP"]
    assert _one_flag(fleet, "--map") == rsu_map
    assert _in_image(rsu_map).is_file()


# --- compose: the Zenoh router ---------------------------------------------------------


def test_router_config_is_a_1x_router_without_multicast_or_plugins() -> None:
    # zenoh.Config.from_file rejects unknown or misplaced keys (those of 0.x included).
    assert _router_json("mode") == "router"
    assert _router_json("scouting/multicast/enabled") is False
    assert _router_json("plugins") == {}
    assert _router_json("connect/endpoints") == []


def _router_port() -> int:
    endpoints = _router_json("listen/endpoints")
    assert isinstance(endpoints, list) and len(endpoints) == 1, endpoints
    match = re.fullmatch(r"tcp/(?:0\.0\.0\.0|\[::\]):(\d+)", endpoints[0])
    assert match is not None, f"the router must listen on every interface: {endpoints}"
    return int(match[1])


def test_router_publishes_its_listen_port() -> None:
    port = _router_port()
    published = _published("zenoh")
    # On every host interface, so that vehicles on the network reach tcp/<host>:port.
    assert published == [(None, port, port, "tcp")]


def test_router_is_started_with_the_mounted_config() -> None:
    zenoh_service = _service("zenoh")
    assert _command("zenoh") == ["-c", "/etc/zenoh/router.json5"]  # the entrypoint runs zenohd
    mounts = {}
    for volume in zenoh_service["volumes"]:
        source, target, *_ = volume.split(":")
        mounts[target] = (DEPLOY / source).resolve()
    assert mounts["/etc/zenoh/router.json5"] == ROUTER_CONFIG


def test_router_healthcheck_watches_the_listen_port() -> None:
    port = _router_port()
    test = " ".join(_service("zenoh")["healthcheck"]["test"])
    assert f":{port:04X} " in test  # /proc/net/tcp writes ports in hexadecimal
    assert "curl" not in test and "wget" not in test


@pytest.mark.parametrize("name", ["rsu", "fleet"])
def test_zenoh_clients_connect_to_the_router_service(name: str) -> None:
    assert _flag_values(_command(name), "--zenoh-connect") == [f"tcp/zenoh:{_router_port()}"]


# --- compose: start order --------------------------------------------------------------


def test_start_order_waits_for_health() -> None:
    rsu = _service("rsu")["depends_on"]
    assert set(rsu) == {"zenoh", "redis"}
    assert rsu["redis"]["condition"] == "service_healthy"
    assert _service("fleet")["depends_on"]["rsu"]["condition"] == "service_healthy"
    assert "rsu" in _service("obu")["depends_on"]
    for name in SERVICES:
        for dependency, spec in (_service(name).get("depends_on") or {}).items():
            if spec.get("condition") == "service_healthy":
                assert "healthcheck" in _service(dependency), f"{dependency} has no healthcheck"


def test_redis_healthcheck_pings() -> None:
    test = " ".join(_service("redis")["healthcheck"]["test"])
    assert "redis-cli ping" in test


# --- the Dockerfile --------------------------------------------------------------------


def test_dockerfile_base_is_pinned_slim_python_311() -> None:
    bases = [args for instruction, args in _dockerfile() if instruction == "FROM"]
    assert len(bases) == 1
    assert re.fullmatch(r"python:3\.11\.\d+-slim-bookworm", bases[0]), bases[0]


def test_dockerfile_runs_apg_as_an_unprivileged_user() -> None:
    rows = _dockerfile()
    users = [i for i, (instruction, _) in enumerate(rows) if instruction == "USER"]
    assert users, "no USER: the image would run as root"
    last = users[-1]
    user = rows[last][1].split(":")[0]
    assert user not in ("root", "0")
    assert all(instruction != "RUN" for instruction, _ in rows[last:])
    entrypoints = [args for instruction, args in rows if instruction == "ENTRYPOINT"]
    assert entrypoints == ['["apg"]']
    assert [args for instruction, args in rows if instruction == "CMD"] == ['["rsu", "--help"]']


def test_dockerfile_installs_the_project_and_sets_the_environment() -> None:
    rows = _dockerfile()
    runs = " ".join(args for instruction, args in rows if instruction == "RUN")
    assert "pip install --no-cache-dir ." in runs
    env = " ".join(args for instruction, args in rows if instruction == "ENV")
    assert "OPENBLAS_NUM_THREADS=1" in env and "PYTHONUNBUFFERED=1" in env
    http_port = _one_flag(_command("rsu"), "--http-port")
    assert [args for instruction, args in rows if instruction == "EXPOSE"] == [http_port]
    workdirs = [args for instruction, args in rows if instruction == "WORKDIR"]
    assert workdirs == ["/app"]  # _in_image maps /app/... to the repository


def test_dockerfile_copies_what_installation_needs_and_exists() -> None:
    copied = []
    for instruction, args in _dockerfile():
        if instruction == "COPY":
            *sources, _ = args.split()
            copied.extend(sources)
    for source in copied:
        assert (ROOT / source).exists(), f"COPY {source}: no such path in the repository"
    for needed in ("pyproject.toml", "README.md", "solver/", "service/", "deploy/maps/"):
        assert needed in copied, f"the image lacks {needed}"


def test_dockerignore_keeps_the_context_small() -> None:
    lines = {
        line.strip().rstrip("/")
        for line in (ROOT / ".dockerignore").read_text(encoding="utf-8").splitlines()
        if line.strip() and not line.startswith("#")
    }
    for excluded in (".venv", ".git", "results", "demo-output", "**/__pycache__"):
        assert excluded in lines, f".dockerignore does not exclude {excluded}"
    # Nothing the Dockerfile copies may be excluded.
    assert not lines & {"solver", "service", "clients", "bench", "deploy", "deploy/maps"}


# --- docs/deploy.md --------------------------------------------------------------------


def test_deploy_doc_names_the_commands_and_keys() -> None:
    doc = (ROOT / "docs" / "deploy.md").read_text(encoding="utf-8")
    for text in (
        "docker compose -f deploy/docker-compose.yml up --build",
        "apg obu --vehicle-id v0 --via zenoh --zenoh-connect tcp/localhost:7447",
        "apg/rsu1/state/",
        "apg/rsu1/advisory/",
        "apg:rsu1:state",
        "apg:rsu1:advisory:",
        "--leave-id",
        "valid_until",
        _service("zenoh")["image"],
        _service("redis")["image"],
    ):
        assert text in doc, f"docs/deploy.md does not mention {text!r}"


def _json_blocks(text: str) -> list[Any]:
    return [json.loads(block) for block in re.findall(r"```json\n(.*?)```", text, re.S)]


def test_deploy_doc_examples_are_valid_messages() -> None:
    doc = (ROOT / "docs" / "deploy.md").read_text(encoding="utf-8")
    blocks = _json_blocks(doc)
    (state,) = [b for b in blocks if "kind" in b]
    decoded = decode_state(json.dumps(state).encode())  # strict, as the RSU decodes
    assert set(state) == set(type(decoded).model_fields)  # every field, none left out
    assert (decoded.entry, decoded.exit, decoded.vehicle_id) == ("S", "N", "cav-real")
    # Northbound 40 m south of the centre: on the map's S->N route, in its lane.
    imap = load_map(_in_image(_environment("rsu")["APG_MAP"]))
    match = imap.match(
        decoded.x, decoded.y, decoded.heading, decoded.entry, decoded.exit, decoded.lane
    )
    assert abs(match.lateral_m) < 0.1 and abs(match.heading_err_rad) < 1e-3
    assert decoded.y == -40.0 and math.isclose(decoded.heading, math.pi / 2, abs_tol=1e-4)
    (advisory,) = [b for b in blocks if "valid_until" in b]
    parsed = Advisory.model_validate(advisory)
    assert parsed.vehicle_id == decoded.vehicle_id and parsed.state_seq == decoded.seq

"""Ed25519 signatures on the wire (service/signing.py): the JWS format against RFC 8037's
own example, properties of signing and checking, an RSU that requires signed states,
advisories a vehicle checks, and POST /v1/states with one signed state."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path
from typing import Any

import httpx
import pytest
from hypothesis import given
from hypothesis import strategies as st

from apg.pki import make_pki
from service import messages as msg
from service.app import create_app
from service.bus.memory import MemoryBus, MemoryHub, MemoryLink
from service.bus.signed import SignedLink
from service.rsu import Rsu
from service.signing import (
    KeySet,
    SignatureError,
    Signer,
    is_signed,
    load_public_key,
    new_key,
    peek,
    public_jwk,
    verify,
)
from tests.service.conftest import S_N, W_E, Server, memory_settings, run_rsu, state

# RFC 8037, appendix A.1 and A.4: the key, and the JWS of "Example of Ed25519 signing"
RFC_JWK = {"kty": "OKP", "crv": "Ed25519", "kid": "rfc8037",
           "d": "nWGxne_9WmC6hEr0kuwsxERJxWl7MmkZcDusAxyuf2A",
           "x": "11qYAYKxCrfVS_7TyWQHOg7hcvPapiMlrwIaaPcHURo"}  # fmt: skip
RFC_JWS = (b"eyJhbGciOiJFZERTQSJ9.RXhhbXBsZSBvZiBFZDI1NTE5IHNpZ25pbmc.hgyY0il_MGCjP0JzlnLWG1PPOt7"
           b"-09PGcvMg3AIbQR6dWbhijcNR4ki4iylGjg5BhVsPt9g7sVvpAr_MuM0KAg")  # fmt: skip


def test_the_signature_is_rfc_8037s_own_example() -> None:
    """Ed25519 is deterministic: our key and signing input give the RFC's signature, so
    any JWS library reads what we write. (The RFC's header has no kid, which ours
    always carry, so peek refuses the example as a message of ours.)"""
    signer = Signer.from_jwk(RFC_JWK)
    signing_input = RFC_JWS.rsplit(b".", 1)[0]
    assert signer.key.sign(signing_input) == peek_sig(RFC_JWS)
    assert public_jwk(RFC_JWK)["x"] == RFC_JWK["x"] and "d" not in public_jwk(RFC_JWK)
    with pytest.raises(SignatureError, match="no kid"):
        peek(RFC_JWS, 1 << 16)
    signed = signer.sign(b"Example of Ed25519 signing")
    assert is_signed(signed) and signed.count(b".") == 2
    header = json.loads(_b64(signed.split(b".")[0]))
    assert header == {"alg": "EdDSA", "kid": "rfc8037"}
    assert verify(signed, KeySet.of([public_jwk(RFC_JWK)])) == (
        "rfc8037",
        b"Example of Ed25519 signing",
    )


def peek_sig(jws: bytes) -> bytes:
    return _b64(jws.rsplit(b".", 1)[1])


def _b64(part: bytes) -> bytes:
    import base64

    return base64.urlsafe_b64decode(part + b"=" * (-len(part) % 4))


KEY = new_key("cav-1")
OTHER = new_key("cav-2")
KEYS = KeySet.of([public_jwk(KEY), public_jwk(OTHER)])


@given(st.binary(max_size=2000))
def test_what_is_signed_comes_back_exactly(payload: bytes) -> None:
    assert verify(Signer.from_jwk(KEY).sign(payload), KEYS) == ("cav-1", payload)


@given(st.binary(min_size=1, max_size=300), st.data())
def test_any_changed_byte_fails(payload: bytes, data: st.DataObject) -> None:
    """A change of any one character of the JWS (header, payload or signature) is
    refused as bad_signature: never taken, never another exception. (Base64 leaves low
    bits unused in a segment's last character: the decoder holds each segment to the one
    text of its bytes, else such a change would pass.)"""
    signed = bytearray(Signer.from_jwk(KEY).sign(payload))
    k = data.draw(st.integers(0, len(signed) - 1))
    new = data.draw(
        st.sampled_from(b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789-_.=")
    )
    if signed[k] == new:
        return
    signed[k] = new
    with pytest.raises(SignatureError) as info:
        verify(bytes(signed), KEYS)
    assert info.value.reason in ("bad_signature", "unsigned")


def test_unknown_keys_plain_messages_and_key_files() -> None:
    stranger = Signer.from_jwk(new_key("cav-1"))  # the same kid, another key
    with pytest.raises(SignatureError, match="does not verify"):
        verify(stranger.sign(b"x"), KEYS)
    with pytest.raises(SignatureError, match="unknown key"):
        verify(Signer.from_jwk(new_key("cav-9")).sign(b"x"), KEYS)
    with pytest.raises(SignatureError) as info:
        verify(b'{"plain": true}', KEYS)
    assert info.value.reason == "unsigned"
    # the signature's last character with an unused low bit flipped: the same bytes
    signed = Signer.from_jwk(KEY).sign(b"x")
    alphabet = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789-_"
    twin = signed[:-1] + bytes([alphabet[alphabet.index(signed[-1]) ^ 1]])
    with pytest.raises(SignatureError, match="canonical"):
        verify(twin, KEYS)
    gateway = KeySet.of([{**public_jwk(KEY), "kid": "fleet", "vehicles": ["v0", "v1"]}])
    assert gateway.may_speak_for("fleet", "v1") and not gateway.may_speak_for("fleet", "v2")
    assert not gateway.may_speak_for("v1", "v1")
    for bad in ([{"kty": "RSA", "kid": "a"}], [{**public_jwk(KEY), "x": "!!"}],
                [public_jwk(KEY), public_jwk(KEY)]):  # fmt: skip
        with pytest.raises(SignatureError):
            KeySet.of(bad)


def _pki(tmp_path: Path) -> Path:
    d = tmp_path / "pki"
    make_pki(d, "t1", ["a", "b"], days=1, gateways={"fleet": ["g0"]})
    return d


def test_an_rsu_that_requires_signed_states(tmp_path: Path) -> None:
    """With --signing-state-keys: a state signed by its own vehicle's key (or by a
    gateway's for one of its vehicles) is taken; unsigned, tampered, or signed by
    another vehicle's key is refused, each by its reason."""
    d = _pki(tmp_path)
    hub = MemoryHub()
    rsu = Rsu(memory_settings(signing={"state_keys": d / "state-keys.jwks"}), MemoryBus(hub, "t1"))
    a, b, fleet = (Signer.load(d / f"{n}.jwk") for n in ("a", "b", "fleet"))
    raw = msg.encode(state("a", S_N, 40, 8, 1))
    rsu.on_state(a.sign(raw))
    rsu.on_state(fleet.sign(msg.encode(state("g0", W_E, 30, 8, 1))))
    assert rsu.registry.get("a") is not None and rsu.registry.get("g0") is not None
    rsu.on_state(msg.encode(state("a", S_N, 41, 8, 2)))  # unsigned
    rsu.on_state(b.sign(msg.encode(state("a", S_N, 41, 8, 2))))  # b as a
    rsu.on_state(fleet.sign(msg.encode(state("a", S_N, 41, 8, 2))))  # the gateway as a
    tampered = a.sign(msg.encode(state("a", S_N, 41, 8, 2))).replace(b".ey", b".ex", 1)
    rsu.on_state(tampered)
    rsu.on_state(b"eyJ" + b"x" * 20)
    assert rsu.metrics.reject_counts() == {"unsigned": 1, "wrong_sender": 2, "bad_signature": 2}
    # without the key set a signed state is unwrapped unchecked (vehicles may sign first)
    open_rsu = Rsu(memory_settings(), MemoryBus(MemoryHub(), "t1"))
    open_rsu.on_state(Signer.from_jwk(new_key("whoever")).sign(raw))
    assert open_rsu.metrics.states_accepted == 1 and open_rsu.metrics.reject_counts() == {}


def test_signed_advisories_checked_by_the_vehicle_and_forgeries_refused(tmp_path: Path) -> None:
    """An RSU with --signing-key signs every advisory and plan; a vehicle link holding
    the RSU's public key takes those, and refuses (counts) an unsigned forgery and one
    signed by a vehicle's key, published straight onto the advisory's key."""
    d = _pki(tmp_path)
    hub = MemoryHub()
    rsu = Rsu(memory_settings(signing={"key": d / "rsu.jwk"}), MemoryBus(hub, "t1"))
    got: list[msg.Advisory] = []
    plans: list[bytes] = []
    checked: list[SignedLink] = []
    rounds: list[int] = []

    async def body(link: MemoryLink) -> None:
        signed = SignedLink(link, signer=Signer.load(d / "a.jwk"),
                            rsu_keys=load_public_key(d / "rsu.pub.jwk"))  # fmt: skip
        checked.append(signed)
        await signed.subscribe_advisories(
            "a", lambda raw: got.append(msg.Advisory.model_validate_json(raw))
        )
        await signed.subscribe_plans(plans.append)
        forged = msg.encode(state("a", S_N, 40, 8, 1))  # any bytes will do
        for seq in range(1, 40):
            rounds.append(seq)
            await signed.publish_state("a", msg.encode(state("a", S_N, 40 + 0.8 * seq, 8, seq)))
            await link.publish_state("b", msg.encode(state("b", W_E, 38 + 0.8 * seq, 8, seq)))
            hub.publish("apg/t1/advisory/a", forged)
            hub.publish("apg/t1/advisory/a", Signer.load(d / "b.jwk").sign(forged))
            await asyncio.sleep(0.1)
            if len(got) >= 5 and plans:
                break

    run_rsu(rsu, hub, body)
    assert len(got) >= 5 and all(a.vehicle_id == "a" and a.rsu_id == "t1" for a in got)
    assert plans and msg.Plan.model_validate_json(plans[0]).rsu_id == "t1"
    # both forgeries refused, every round (the memory hub delivers synchronously)
    assert checked[0].unverified == 2 * len(rounds)
    assert rsu.metrics.reject_counts() == {}  # a's signed states taken unchecked


def test_post_states_takes_one_signed_state(tmp_path: Path) -> None:
    d = _pki(tmp_path)
    bus = MemoryBus(MemoryHub(), "t1")
    settings = memory_settings(http={"port": 0}, signing={"state_keys": d / "state-keys.jwks"})
    app = create_app(settings, bus)
    a = Signer.load(d / "a.jwk")

    async def main(server: Server) -> list[Any]:
        out: list[Any] = []
        async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{server.port}") as http:
            jose = {"content-type": "application/jose"}
            signed = a.sign(msg.encode(state("a", S_N, 40, 8, 1)))
            ok = await http.post("/v1/states", content=signed, headers=jose)
            out.append((ok.status_code, ok.json()))
            plain = await http.post("/v1/states", content=msg.encode(state("a", S_N, 41, 8, 2)),
                                    headers={"content-type": "application/json"})  # fmt: skip
            out.append((plain.status_code, plain.json()["detail"][0]["reason"]))
            bad = await http.post("/v1/states", content=b"eyJhbGciOi.x.y", headers=jose)
            out.append((bad.status_code, bad.json()["detail"][0]["reason"]))
        return out

    with Server(app) as server:
        got = asyncio.run(main(server))
    assert got == [(200, {"accepted": 1, "rejected": []}), (422, "unsigned"),
                   (422, "bad_signature")]  # fmt: skip

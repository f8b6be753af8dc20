"""bridge.messages and bridge.schema: the declarations, exact encoding, every rejection reason, the
generated docs tables, RejectCounter, try_decode, keys."""

from __future__ import annotations

import dataclasses
import struct
import threading

import numpy as np
import pytest
from helpers import ROOT

from bridge.keys import KeyExprError, keys
from bridge.messages import (
    ACTUATOR_SIZE,
    CONTROL_COMPLETE,
    CONTROL_SIZE,
    MAX_HORIZON,
    REJECT_REASONS,
    STATE_SIZE,
    VERSION,
    WIRE,
    ActuatorMsg,
    ControlMsg,
    SetpointMsg,
    StateMsg,
    decode,
    encode,
    reference_size,
    try_decode,
    validate,
)
from bridge.schema import AtLeast, Dim, Field, MessageError, Schema, Wire, generated
from foundation.rejects import RejectCounter
from foundation.state import Prediction

RNG = np.random.default_rng(1234)


def random_state(rng: np.random.Generator = RNG) -> np.ndarray:
    x = rng.normal(size=13) * np.array([50.0] * 3 + [5.0] * 3 + [1.0] * 4 + [3.0] * 3)
    x[6:10] /= np.linalg.norm(x[6:10])
    return x


def state_msg() -> StateMsg:
    return StateMsg(123456, 1_700_000_000_123_456_789, random_state())


def reference_msg(n: int = 30) -> Prediction:
    X = np.array([random_state() for _ in range(n + 1)])
    U = RNG.normal(size=(n, 4))
    return Prediction(300, 17, 0.3, X[0], X, U, 12.5)


def actuator_msg() -> ActuatorMsg:
    return ActuatorMsg(42, 99, 98, RNG.uniform(0, 1000, 4))


def all_messages() -> list[StateMsg | Prediction | ActuatorMsg]:
    return [state_msg(), reference_msg(), reference_msg(1), reference_msg(MAX_HORIZON), actuator_msg()]


def fields_bitwise_equal(a: object, b: object) -> bool:
    for f in dataclasses.fields(a):  # type: ignore[arg-type]
        va, vb = getattr(a, f.name), getattr(b, f.name)
        if isinstance(va, np.ndarray):
            if va.dtype != np.float64 or vb.dtype != np.float64 or va.shape != vb.shape:
                return False
            if va.tobytes() != vb.tobytes():
                return False
        elif isinstance(va, float):
            if struct.pack("<d", va) != struct.pack("<d", vb):
                return False
        elif va != vb or type(va) is not type(vb):
            return False
    return True


# ---------------------------------------------------------------------------- round trips


@pytest.mark.parametrize("msg", all_messages(), ids=lambda m: type(m).__name__)
def test_round_trip_is_bit_identical(msg: StateMsg | Prediction | ActuatorMsg) -> None:
    data = encode(msg)
    back = decode(data)
    assert type(back) is type(msg)
    assert fields_bitwise_equal(msg, back)
    assert back == msg and hash(back) == hash(msg)
    assert encode(back) == data


def test_awkward_floats_survive_exactly() -> None:
    x = random_state()
    x[0] = -0.0
    x[1] = 5e-324  # smallest subnormal
    x[2] = np.nextafter(1.0, 2.0)
    x[3] = 1.7976931348623157e308
    back = decode(encode(StateMsg(0, 0, x)), StateMsg)
    assert back.x.tobytes() == x.tobytes()
    assert np.signbit(back.x[0])


def test_sizes_and_layout() -> None:
    assert len(encode(state_msg())) == STATE_SIZE == 128
    assert len(encode(actuator_msg())) == ACTUATOR_SIZE == 64 == 8 + 3 * 8 + 4 * 8
    assert len(encode(reference_msg(30))) == reference_size(30) == 48 + 8 * (26 + 17 * 30)
    assert len(encode(ControlMsg(5000, CONTROL_COMPLETE, 5000))) == CONTROL_SIZE == 32
    data = encode(state_msg())
    assert data[:2] == b"QC" and data[2] == 1 and data[3] == VERSION == 5


def test_decoded_arrays_are_read_only_and_messages_frozen() -> None:
    msg = decode(encode(reference_msg()), Prediction)
    with pytest.raises(ValueError):
        msg.X[0, 0] = 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        msg.tick = 5  # type: ignore[misc]
    assert msg.N == 30 and msg.X.shape == (31, 13) and msg.U.shape == (30, 4)


def test_constructor_copies_its_input() -> None:
    x = random_state()
    msg = StateMsg(1, 0, x)
    x[0] = 1e9
    assert msg.x[0] != 1e9


def test_constructor_rejects_bad_shapes_and_types() -> None:
    with pytest.raises(ValueError, match="shape"):
        StateMsg(0, 0, np.zeros(12))
    with pytest.raises(ValueError, match="shape"):
        Prediction(0, 0, 0.3, np.zeros(13), np.zeros((3, 13)), np.zeros((3, 4)), 1.0)
    with pytest.raises(TypeError):
        StateMsg(1.5, 0, random_state())  # type: ignore[arg-type]
    with pytest.raises(TypeError):
        StateMsg(True, 0, random_state())
    with pytest.raises(ValueError, match="int64"):
        StateMsg(2**63, 0, random_state())
    assert StateMsg(np.int64(7), 0, random_state()).tick == 7
    with pytest.raises(ValueError, match="shape"):
        ActuatorMsg(0, 0, 0, np.zeros(8))
    with pytest.raises(TypeError):
        ActuatorMsg(0, 0, 0, np.zeros(4), np.zeros(4))  # type: ignore[call-arg]  # no u since version 2


def test_restamped_prediction_changes_only_the_stamp() -> None:
    r = reference_msg()
    s = r.restamped(123)
    assert s.stamp_ns == 123 and r.stamp_ns == 17 and s != r
    a, b = encode(r), encode(s)
    assert a[:16] == b[:16] and a[24:] == b[24:]  # tick at 8, stamp_ns at 16


def test_in_memory_pipeline_equals_object_pipeline() -> None:
    """Passing encoded bytes instead of objects changes nothing, bit for bit."""
    msgs = all_messages()
    via_bytes = [decode(encode(m)) for m in msgs]
    assert [encode(m) for m in via_bytes] == [encode(m) for m in msgs]


def test_expect_type() -> None:
    data = encode(state_msg())
    assert isinstance(decode(data, StateMsg), StateMsg)
    with pytest.raises(MessageError) as e:
        decode(data, Prediction)
    assert e.value.reason == "type"


def test_decode_accepts_bytearray_memoryview_and_zbytes_like() -> None:
    data = encode(state_msg())

    class FakeZBytes:
        def to_bytes(self) -> bytes:
            return data

    assert decode(bytearray(data)) == decode(memoryview(data)) == decode(FakeZBytes())


# ---------------------------------------------------------------------------- rejections


def _patch(data: bytes, offset: int, fmt: str, value: object) -> bytes:
    b = bytearray(data)
    struct.pack_into(fmt, b, offset, value)
    return bytes(b)


def bad_inputs() -> list[tuple[str, bytes]]:
    s, r, a = encode(state_msg()), encode(reference_msg(5)), encode(actuator_msg())
    c = encode(ControlMsg(5000, CONTROL_COMPLETE, 5000))
    sp = encode(SetpointMsg(300, 2, np.array([1.0, 2.0, -1.0]), 0.0, 1.0))
    n5 = 5
    x_row = 48 + 8 * 13  # first row of X in a Prediction
    cases: list[tuple[str, bytes]] = [
        ("size", b""),
        ("size", s[:7]),
        ("size", s[:-1]),
        ("size", s + b"\0"),
        ("size", r[:-8]),
        ("size", a + b"\0" * 8),
        ("magic", b"XX" + s[2:]),
        ("type", s[:2] + bytes([9]) + s[3:]),
        ("version", s[:3] + bytes([1]) + s[4:]),  # the wire format before ActuatorMsg lost u
        ("version", a[:3] + bytes([2]) + a[4:]),  # before Prediction.flags and ControlMsg
        ("size", c + b"\0"),
        ("header", _patch(c, 4, "<I", 1)),
        ("tick", _patch(c, 8, "<q", -1)),
        ("control", _patch(c, 16, "<q", 7)),  # unknown kind
        ("control", _patch(c, 24, "<q", -1)),  # negative planned ticks
        ("flags", _patch(r, 40, "<q", 16)),  # an unknown Prediction flag
        ("version", r[:3] + bytes([0]) + r[4:]),
        ("header", _patch(s, 4, "<I", 3)),
        ("horizon", _patch(r, 4, "<I", 0)),
        ("horizon", _patch(r, 4, "<I", MAX_HORIZON + 1)),
        ("horizon", _patch(r, 4, "<I", 2**32 - 1)),
        ("size", _patch(r, 4, "<I", n5 + 1)),  # N says 6 but the payload is for 5
        ("tick", _patch(s, 8, "<q", -1)),
        ("tick", _patch(r, 8, "<q", -5)),
        ("tick", _patch(a, 8, "<q", -(2**63))),
        ("stamp", _patch(s, 16, "<q", -1)),
        ("stamp", _patch(a, 24, "<q", -1)),  # state_stamp_ns
        ("nonfinite", _patch(s, 24, "<d", float("nan"))),
        ("nonfinite", _patch(s, 24 + 8 * 12, "<d", float("inf"))),
        ("nonfinite", _patch(r, 24, "<d", float("nan"))),  # h
        ("nonfinite", _patch(r, 32, "<d", float("-inf"))),  # solve_ms
        ("nonfinite", _patch(r, len(r) - 8, "<d", float("nan"))),  # last U entry
        ("nonfinite", _patch(a, 32, "<d", float("nan"))),  # omega
        ("nonfinite", _patch(a, len(a) - 8, "<d", float("inf"))),  # last omega entry
        ("quaternion", _patch(s, 24 + 8 * 6, "<d", 1.5)),  # q_w of x
        ("quaternion", _patch(r, 48 + 8 * 6, "<d", 2.0)),  # q_w of x0
        ("quaternion", _patch(r, x_row + 8 * (13 * 3 + 7), "<d", 1.5)),  # a q_x in row 3 of X
        ("sample_time", _patch(r, 24, "<d", 0.0)),
        ("sample_time", _patch(r, 24, "<d", -0.3)),
        ("solve_time", _patch(r, 32, "<d", -1.0)),
        ("motor_speed", _patch(a, 32 + 8, "<d", -1.0)),
        ("speed", _patch(sp, len(sp) - 8, "<d", 0.0)),  # a set point's speed must be > 0
        ("nonfinite", _patch(sp, 24, "<d", float("nan"))),  # its x
        ("version", sp[:3] + bytes([3]) + sp[4:]),  # before SetpointMsg
        ("size", sp[:-8]),
    ]
    return cases


@pytest.mark.parametrize(("reason", "data"), bad_inputs())
def test_every_rejection_reason(reason: str, data: bytes) -> None:
    assert reason in REJECT_REASONS
    with pytest.raises(MessageError) as e:
        decode(data)
    assert e.value.reason == reason
    assert isinstance(e.value, ValueError)
    text = str(e.value)
    assert text.startswith(reason + ":") and "\n" not in text


def test_all_reasons_are_exercised() -> None:
    # "future" and "stale" are the receivers' acceptance windows (tests/integration/test_acceptance.py)
    exercised = {r for r, _ in bad_inputs()} | {"type", "malformed", "future", "stale"}
    assert exercised == set(REJECT_REASONS)


def test_quaternion_tolerance_boundary() -> None:
    x = random_state()
    x[6:10] *= 1 + 0.9e-3
    decode(encode(StateMsg(0, 0, x)))  # accepted
    x[6:10] *= (1 + 1.2e-3) / (1 + 0.9e-3)
    with pytest.raises(MessageError, match="quaternion"):
        decode(encode(StateMsg(0, 0, x)))


def test_predicted_states_may_drift_from_unit_quaternions() -> None:
    """RK4 at h_p does not keep |q| = 1: a prediction drifting by 1.2e-3 is a valid reference."""
    r = reference_msg()
    X = r.X.copy()
    X[5:, 6:10] *= 1 - 1.2e-3
    decode(encode(Prediction(r.tick, 0, r.h, r.x0, X, r.U, 1.0)))  # accepted
    X[7, 6:10] *= 1.1
    with pytest.raises(MessageError, match=r"X\[7\] quaternion"):
        decode(encode(Prediction(r.tick, 0, r.h, r.x0, X, r.U, 1.0)))
    x0 = r.x0.copy()
    x0[6:10] *= 1 - 1.2e-3  # but the state it was computed from is a measurement: strict
    with pytest.raises(MessageError, match="x0 quaternion"):
        decode(encode(Prediction(r.tick, 0, r.h, x0, r.X, r.U, 1.0)))


def test_validate_matches_decode() -> None:
    x = random_state()
    x[3] = np.nan
    bad = StateMsg(0, 0, x)
    with pytest.raises(MessageError) as e:
        validate(bad)
    assert e.value.reason == "nonfinite"
    encode(bad)  # encode does not check values


# ---------------------------------------------------------------------------- the declarations

README = ROOT / "bridge" / "README.md"


def test_the_readme_tables_are_the_declarations() -> None:
    assert generated(README.read_text()) == WIRE.markdown(), \
        "bridge/README.md differs from bridge/messages.py: python -m bridge.messages --write bridge/README.md"


@pytest.mark.parametrize("codec", WIRE.codecs, ids=lambda c: c.name)
def test_each_class_has_exactly_the_declared_fields(codec: object) -> None:
    schema = codec.schema  # type: ignore[attr-defined]
    assert {f.name for f in dataclasses.fields(schema.cls)} == {f.name for f in schema.fields}
    assert {f.valid.reason for f in schema.fields if f.valid} <= set(REJECT_REASONS)


@dataclasses.dataclass(frozen=True, eq=False)
class _Toy:
    a: np.ndarray
    k: int
    spare: int
    b: np.ndarray


def test_the_codec_is_generic() -> None:
    """Scalars after an array, a uint8, a length from the preamble: the layouts our messages do not use."""
    m = Dim("M", 0, 3, "horizon")
    toy = Wire(b"TT", 9, [Schema(7, _Toy, (
        Field("a", "float64", (2,), "m", None, "first"),
        Field("k", "int64", (), "", AtLeast(0, "tick"), "a count"),
        Field("spare", "uint8", (), "", None, "spare"),
        Field("b", "float64", (m + 1, 2), "", None, "rows"),
    ), "a toy")])
    msg = _Toy(np.array([1.0, -2.0]), 5, 255, np.arange(6.0).reshape(3, 2))
    data = toy.encode(msg)
    assert data == struct.pack("<2sBBI2dqB6d", b"TT", 7, 9, 2, 1.0, -2.0, 5, 255, *range(6))
    back = toy.decode(data, _Toy)
    assert fields_bitwise_equal(msg, back) and back.b.shape == (3, 2)
    with pytest.raises(MessageError) as e:
        toy.decode(data[:-8])
    assert e.value.reason == "size"
    with pytest.raises(MessageError) as e:
        toy.decode(_patch(data, 4, "<I", 4))
    assert e.value.reason == "horizon"
    with pytest.raises(MessageError) as e:
        toy.decode(_patch(data, 24, "<q", -1))
    assert e.value.reason == "tick"
    assert "| 33 | `b` | float64 | M+1, 2 |" in toy.markdown()


# ---------------------------------------------------------------------------- counter / try_decode


def test_try_decode_counts_and_never_raises() -> None:
    c = RejectCounter()
    good = encode(state_msg())
    assert try_decode(good, c) == decode(good)
    for reason, data in bad_inputs():
        assert try_decode(data, c) is None, reason
    assert try_decode(None, c) is None  # not bytes at all
    assert try_decode(12, c) is None  # an int must not become 12 zero bytes
    assert try_decode(good, c, Prediction) is None
    assert c.accepted == 1
    expected: dict[str, int] = {}
    for reason, _ in bad_inputs():
        expected[reason] = expected.get(reason, 0) + 1
    expected["malformed"] = 2
    expected["type"] = expected.get("type", 0) + 1
    assert c.counts() == expected
    assert c.total == sum(expected.values())
    assert c["nonexistent"] == 0
    assert c.last.startswith("type:")
    c.reset()
    assert c.total == 0 and c.accepted == 0 and c.counts() == {} and c.last == ""


def test_try_decode_survives_random_bytes() -> None:
    c = RejectCounter()
    rng = np.random.default_rng(7)
    for n in [0, 1, 8, 60, 64, 124, 128, 500, 4328]:
        for _ in range(20):
            data = rng.bytes(n)
            assert try_decode(data, c) is None
            assert try_decode(b"QC\x01" + bytes([VERSION]) + data, c) is None
    assert c.accepted == 0 and c.total == 360


def test_counter_is_thread_safe() -> None:
    c = RejectCounter()

    def work() -> None:
        for _ in range(2000):
            c.reject("size")
            c.accept()

    threads = [threading.Thread(target=work) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert c["size"] == 16000 and c.accepted == 16000


# ---------------------------------------------------------------------------- keys


def test_keys_layout() -> None:
    k = keys()
    assert k.state == "quadcascade/uav0/state"
    assert k.reference == "quadcascade/uav0/reference"
    assert k.events == "quadcascade/uav0/events"
    assert k.metrics == "quadcascade/uav0/metrics"
    assert k.event("plant") == "quadcascade/uav0/events/plant"
    assert k.metric("bridge") == "quadcascade/uav0/metrics/bridge"
    assert k.all == "quadcascade/uav0/**"
    assert keys("uav7", "lab/sim").state == "lab/sim/uav7/state"


def test_keys_are_valid_zenoh_key_expressions() -> None:
    zenoh = pytest.importorskip("zenoh")
    k = keys("uav-3_x")
    for e in (k.state, k.reference, k.events_all, k.metrics_all, k.event("plant"), k.all):
        zenoh.KeyExpr(e)


@pytest.mark.parametrize("vehicle", ["", "a/b", "uav*", "**", "uav$1", "uav#", "uav?", "uav 0", "uav\n"])
def test_bad_vehicle_ids(vehicle: str) -> None:
    with pytest.raises(KeyExprError) as e:
        keys(vehicle)
    assert "vehicle id" in str(e.value)
    assert isinstance(e.value, ValueError)


@pytest.mark.parametrize("prefix", ["", "/quadcascade", "quadcascade/", "a//b", "a/*", "a/$b"])
def test_bad_prefixes(prefix: str) -> None:
    with pytest.raises(KeyExprError):
        keys("uav0", prefix)


def test_bad_service_name() -> None:
    with pytest.raises(KeyExprError, match="service name"):
        keys().event("a/b")

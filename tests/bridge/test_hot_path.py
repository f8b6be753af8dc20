"""The 500 Hz loop's fast MAVLink path (bridge.mavlink_codec) against pymavlink's own, and the
per-hop breakdown (foundation.hops)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from bridge import mavlink_codec as mc
from bridge import mavlink_mapping as mav
from bridge.messages import ActuatorMsg, StateMsg
from foundation import hops

KEY = bytes(range(32))


def _state(tick: int, seed: int = 0) -> StateMsg:
    x = np.random.default_rng(seed).normal(size=13)
    x[6:10] /= np.linalg.norm(x[6:10])
    return StateMsg(tick, 1_700_000_000_000_000_000 + tick, x)


def _hot_messages(tick: int) -> list[mav.MAVLinkMessage]:
    return [*mav.state_messages(_state(tick, tick), 1000), mav.heartbeat(mav.ATTITUDE_CTRL, armed=True),
            *mav.actuator_messages(ActuatorMsg(tick, 5, 6, np.array([0.0, 100.0, 250.5, 0.0])), 1000.0, 1000,
                                   lockstep=True)]


def _slow_parse(codec: mc.MavCodec, data: bytes) -> list[mav.MAVLinkMessage]:
    codec._fast.parse = lambda _data: None  # type: ignore[method-assign]
    return codec.parse(data)


@pytest.mark.parametrize("signed", [False, True])
def test_fast_pack_makes_pymavlinks_bytes(signed: bool) -> None:
    sg = mc.Signing(KEY, 3) if signed else None
    fast, slow = mc.MavCodec(mav.PLANT, signing=sg), mc.MavCodec(mav.PLANT, signing=sg)
    for tick in range(5):
        msgs = _hot_messages(tick)
        fast._tx.signing.timestamp = slow._tx.signing.timestamp = 10**15 + 7 * tick  # ahead of the wall clock
        fast._tx.seq = slow._tx.seq = 250 + tick  # wraps
        want = []
        for m in msgs:
            want.append(m.pack(slow._tx))
            slow._tx.seq = (slow._tx.seq + 1) % 256
        assert fast.pack(*msgs) == b"".join(want)


def _fields(m: mav.MAVLinkMessage) -> tuple[object, ...]:
    return (m.get_type(), m.get_srcSystem(), m.get_srcComponent(), m.get_seq(), m.get_signed(),
            tuple(repr(getattr(m, n)) for n in m.fieldnames))


@pytest.mark.parametrize("signed", [False, True])
def test_fast_parse_decodes_what_pymavlink_decodes(signed: bool) -> None:
    tx = mc.MavCodec(mav.PLANT, signing=mc.Signing(KEY, 3) if signed else None)
    fast = mc.MavCodec(mav.ATTITUDE_CTRL, signing=mc.Signing(KEY, 1) if signed else None)
    slow = mc.MavCodec(mav.ATTITUDE_CTRL, signing=mc.Signing(KEY, 1) if signed else None)
    hot = fast._fast.parse
    taken = []
    fast._fast.parse = lambda data: taken.append(hot(data)) or taken[-1]  # type: ignore[method-assign]
    for tick in range(5):
        data = tx.pack(*_hot_messages(tick))
        got = fast.parse(data)
        assert taken[-1] is not None  # the hot path took it
        assert [_fields(m) for m in got] == [_fields(m) for m in _slow_parse(slow, data)]
        assert len(got) == 5
    assert fast.counter.total == 0 and slow.counter.total == 0
    assert mav.states_from_messages(got, 1000)[0].tick == 4


def test_fast_parse_hands_anything_else_to_the_full_parser() -> None:
    tx = mc.MavCodec(mav.PLANT, signing=mc.Signing(KEY, 3))
    rx = mc.MavCodec(mav.ATTITUDE_CTRL, signing=mc.Signing(KEY, 1))
    good = tx.pack(*mav.state_messages(_state(1), 1000))
    assert len(rx.parse(good)) == 2
    # the same datagram again: a replay, refused by the full parser with its reason
    assert rx._fast.parse(good) is None
    assert rx.parse(good) == [] and rx.counter["mavlink_replay"] == 2
    nxt = tx.pack(*mav.state_messages(_state(2), 1000))
    bad_crc = bytearray(nxt)
    bad_crc[12] ^= 0xFF
    assert rx._fast.parse(bytes(bad_crc)) is None
    rx.parse(bytes(bad_crc))
    assert rx.counter["mavlink_crc"] + rx.counter["mavlink_bad_signature"] >= 1
    forged = mc.MavCodec(mav.PLANT, signing=mc.Signing(os.urandom(32), 3)).pack(
        *mav.state_messages(_state(3), 1000))
    assert rx.parse(forged) == [] and rx.counter["mavlink_bad_signature"] == 2
    unsigned = mc.MavCodec(mav.PLANT).pack(*mav.state_messages(_state(4), 1000))
    assert rx.parse(unsigned) == [] and rx.counter["mavlink_unsigned"] == 2
    # a frame of another message beside the hot ones: the full parser takes the whole datagram
    mixed = tx.pack(*mav.state_messages(_state(5), 1000), mav.mavlink.MAVLink_system_time_message(1, 2))
    assert rx._fast.parse(mixed) is None
    # the refusals moved no stream's timestamp: the next genuine datagram is accepted on the hot path
    assert len(rx.parse(mixed)) == 3
    last = tx.pack(*mav.state_messages(_state(6), 1000))
    assert rx._fast.parse(last) is not None


def test_nonfinite_and_bad_quaternion_are_still_refused_on_the_hot_path() -> None:
    tx, rx = mc.MavCodec(mav.PLANT), mc.MavCodec(mav.ATTITUDE_CTRL)
    odo = mav.state_to_odometry(_state(1), 1000)
    odo.vx = float("nan")
    assert rx.parse(tx.pack(odo)) == [] and rx.counter["mavlink_nonfinite"] == 1
    odo = mav.state_to_odometry(_state(2), 1000)
    odo.q = [1.0, 0.5, 0.0, 0.0]
    assert rx.parse(tx.pack(odo)) == [] and rx.counter["mavlink_quaternion"] == 1
    odo = mav.state_to_odometry(_state(3), 1000)
    odo.pose_covariance = [float("nan")] * 21  # NaN means "unknown" there
    assert len(rx.parse(tx.pack(odo))) == 1


def test_breakdown_adds_up_to_the_control_latency(tmp_path: object) -> None:
    from pathlib import Path

    folder = Path(str(tmp_path))
    out, inn, att = hops.HopLog(hops.PLANT_OUT), hops.HopLog(hops.PLANT_IN), hops.HopLog(hops.ATTITUDE)
    for k in range(0, 100, 10):
        out.add(k, 20.0, 30.0, 10.0)  # the state left the plant 60 us after its stamp
        att.add(k, 90.0, 40.0, 50.0 + k, 30.0, 10.0)  # 30 us on the wire; done at 220 + k us
        inn.add(k, 260.0 + k, 35.0)  # 40 us back; decoded at 295 + k us
    att.add(999, 1.0, 1.0, 1.0, 1.0, 1.0)  # a tick the plant never heard: left out
    out.save(folder / "plant.hops.npz")
    inn.save(folder / "plant.in.hops.npz")
    att.save(folder / "attitude.hops.npz")
    b = hops.breakdown(folder)
    assert b is not None
    assert b["total"]["n"] == 10
    assert b["wire + wake-up to attitude"]["median"] == pytest.approx(30.0)
    assert b["wire + wake-up to plant"]["median"] == pytest.approx(40.0)
    assert b["total"]["median"] == pytest.approx(295.0 + 45.0)
    parts = sum(b[h]["median"] or 0.0 for h in hops.HOPS if h not in ("total", "attitude compute"))
    assert parts + b["attitude compute"]["median"] == pytest.approx(b["total"]["median"])
    assert hops.breakdown(folder / "nowhere") is None


# -- scheduling of the loop (foundation.realtime) ------------------------------------------------


def test_cpu_lists_and_priorities_parse_or_say_what_is_wrong() -> None:
    import argparse

    from foundation import realtime

    assert realtime.cpu_list("1") == {1}
    assert realtime.cpu_list("0,2-3") == {0, 2, 3}
    for bad in ("", "x", "3-1", "-1"):
        with pytest.raises(argparse.ArgumentTypeError, match="not a CPU list"):
            realtime.cpu_list(bad)
    assert realtime.rt_priority("50") == 50
    with pytest.raises(argparse.ArgumentTypeError, match=r"1\.\.99"):
        realtime.rt_priority("0")


def test_tune_pins_and_refuses_what_it_cannot_do(monkeypatch: pytest.MonkeyPatch) -> None:
    import argparse

    from foundation import realtime
    from foundation.errors import UsageError

    have = os.sched_getaffinity(0)
    try:
        cpu = min(have)
        line = realtime.tune(argparse.Namespace(cpu=frozenset({cpu}), rt_priority=None), True)
        assert f"pinned to CPU {cpu}" in line and "timer slack 1 us" in line
        assert os.sched_getaffinity(0) == {cpu}
        with pytest.raises(UsageError, match="lets the process use CPUs"):
            realtime.tune(argparse.Namespace(cpu=frozenset({max(have) + 64}), rt_priority=None), False)

        def refuse(*_args: object) -> None:
            raise PermissionError(1, "Operation not permitted")

        monkeypatch.setattr(os, "sched_setscheduler", refuse)
        monkeypatch.setattr(realtime, "fifo_permitted", lambda _prio: False)
        with pytest.raises(UsageError, match="SCHED_FIFO needs CAP_SYS_NICE"):
            realtime.tune(argparse.Namespace(cpu=None, rt_priority=10), False)
        monkeypatch.setattr(realtime, "fifo_permitted", lambda _prio: True)  # privileged, but no RT budget
        with pytest.raises(UsageError, match="its cgroup has no realtime time"):
            realtime.tune(argparse.Namespace(cpu=None, rt_priority=10), False)
        assert realtime.tune(argparse.Namespace(cpu=None, rt_priority=None), False) == "default scheduling"
    finally:
        os.sched_setaffinity(0, have)
    pins = realtime.pinning(frozenset({0, 1}))
    assert pins == {"attitude": {1}, "plant": {0}}
    assert realtime.pinning(frozenset({3})) == {"attitude": {3}, "plant": {3}}


def test_a_service_with_a_bad_cpu_stops_with_one_line(tmp_path: object) -> None:
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "quadcascade", "plant", "--insecure", "--cpu", "4096",
                        "--run-mode", "realtime", "--out", str(tmp_path)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    assert "[plant] error: --cpu 4096: this machine lets the process use CPUs" in r.stderr
    assert "Traceback" not in r.stderr


def test_fifo_permission_is_read_from_the_capabilities_and_the_rtprio_limit(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import resource

    from foundation import realtime

    monkeypatch.setattr(resource, "getrlimit", lambda _which: (0, 0))  # no RLIMIT_RTPRIO allowance
    status = tmp_path / "status"
    status.write_text("Name:\tpython\nCapEff:\t0000000000800000\n")  # CAP_SYS_NICE only (bit 23)
    assert realtime.fifo_permitted(50, str(status))
    status.write_text("Name:\tpython\nCapEff:\t00000000a80425fb\n")  # docker's default set: no CAP_SYS_NICE
    assert not realtime.fifo_permitted(50, str(status))
    assert not realtime.fifo_permitted(50, str(tmp_path / "missing"))
    monkeypatch.setattr(resource, "getrlimit", lambda _which: (60, 60))  # an rtprio limit that allows 50
    assert realtime.fifo_permitted(50, str(status)) and not realtime.fifo_permitted(70, str(status))


def test_bench_wire_says_which_case_it_could_not_fly() -> None:
    from quadcascade import bench

    res = {"duration_s": 1.0, "runs": {},
           "skipped": {"realtime cascade fifo": "SCHED_FIFO needs CAP_SYS_NICE"}}
    assert "realtime cascade fifo  not flown: SCHED_FIFO needs CAP_SYS_NICE" in bench.format_wire(res)


def test_the_fifo_probe_tries_in_its_own_thread_and_says_why_not(monkeypatch: pytest.MonkeyPatch) -> None:
    from foundation import realtime

    policy = os.sched_getscheduler(0)
    realtime.fifo_refusal(50)  # whatever this machine allows: the calling thread keeps its scheduling
    assert os.sched_getscheduler(0) == policy

    def refuse(*_args: object) -> None:
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    monkeypatch.setattr(realtime, "fifo_permitted", lambda _prio: False)
    assert "SCHED_FIFO needs CAP_SYS_NICE" in (realtime.fifo_refusal(50) or "")
    monkeypatch.setattr(realtime, "fifo_permitted", lambda _prio: True)
    assert "its cgroup has no realtime time" in (realtime.fifo_refusal(50) or "")
    monkeypatch.setattr(os, "sched_setscheduler", lambda *_args: None)
    assert realtime.fifo_refusal(50) is None


def test_a_container_capped_by_a_shared_parent_group_says_so_once(tmp_path: Path) -> None:
    """cgroup v1 with Docker's cgroupfs driver: /docker/<id> weighs the containers together like one
    process; the note names the weights. Outside a container, at the top level or in a private
    cgroup namespace: no note."""
    from foundation import realtime

    marker = tmp_path / "dockerenv"
    marker.touch()
    cg = tmp_path / "cgroup"
    cpu = tmp_path / "sys" / "cpu"
    (cpu / "docker" / "abc").mkdir(parents=True)
    (cpu / "docker" / "abc" / "cpu.shares").write_text("4096\n")
    (cpu / "docker" / "cpu.shares").write_text("1024\n")
    cg.write_text("3:cpuset:/docker/abc\n1:cpu,cpuacct:/docker/abc\n")
    note = realtime.cgroup_note(str(cg), str(tmp_path / "sys"), str(marker))
    assert note is not None and "cpu.shares 4096 inside /docker (cpu.shares 1024)" in note
    assert "QC_CGROUP_PARENT" in note
    (cpu / "docker" / "cpu.shares").write_text("8192\n")  # the host gave the group more: nothing to say
    assert realtime.cgroup_note(str(cg), str(tmp_path / "sys"), str(marker)) is None
    (cpu / "docker" / "cpu.shares").unlink()  # seen from inside: the parent is not mounted
    assert "Docker's default" in str(realtime.cgroup_note(str(cg), str(tmp_path / "sys"), str(marker)))
    cg.write_text("1:cpu,cpuacct:/abc\n")  # QC_CGROUP_PARENT=/: beside the host's processes
    assert realtime.cgroup_note(str(cg), str(tmp_path / "sys"), str(marker)) is None
    cg.write_text("0::/\n")  # cgroup v2, private namespace
    assert realtime.cgroup_note(str(cg), str(tmp_path / "sys"), str(marker)) is None
    assert realtime.cgroup_note(str(cg), str(tmp_path / "sys"), str(tmp_path / "none")) is None

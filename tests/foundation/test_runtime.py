"""The service loop (foundation.runtime) in process, with fake links: routing, timers, the end of
the run, stop, peer loss and a crashing handler (each ends with the record written and the
exit code :func:`foundation.service.run_service` gives)."""

from __future__ import annotations

import json
import os
import signal
import socket
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from bridge import mavlink_mapping as mav
from bridge.keys import keys
from bridge.mavlink_codec import MavCodec
from bridge.messages import (
    CONTROL_COMPLETE,
    RUN_COMPLETE,
    ActuatorMsg,
    ControlMsg,
    Prediction,
    StateMsg,
    decode,
    encode,
)
from foundation import host, runtime
from foundation.config import Config
from foundation.errors import EXIT_PEER, EXIT_RUNTIME, PeerError
from foundation.runargs import RunSpec
from foundation.runtime import Outcome, Runtime
from foundation.service import PeerWatch, StopFlag, run_service
from foundation.state import hover_state
from foundation.ticks import ticks_for
from model import quadrotor


class FakeLink:
    """Payloads handed in by the test; ``pipe``: readable through a descriptor (else the waker)."""

    def __init__(self, rt: Runtime, *batches: list[Any], pipe: bool = False) -> None:
        self.rt, self.batches, self.closed = rt, list(batches), False
        self.r, self.w = os.pipe() if pipe else (-1, -1)
        if pipe:
            os.write(self.w, b"x" * len(self.batches))  # one byte per batch waiting
        self.calls = 0

    def put(self, *items: Any) -> None:
        self.batches.append(list(items))
        if self.w >= 0:
            os.write(self.w, b"x")
        else:
            self.rt.waker.wake()

    def fileno(self) -> int:
        return self.r

    def recv(self) -> Sequence[Any]:
        self.calls += 1
        if self.r >= 0 and self.batches:
            os.read(self.r, 1)
        return self.batches.pop(0) if self.batches else ()

    def close(self) -> None:
        self.closed = True
        if self.r >= 0:
            os.close(self.r)
            os.close(self.w)


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


class Service:
    """A toy service: echoes inputs to an output list, ends on "end", crashes on "crash"."""

    def __init__(self, rt: Runtime) -> None:
        self.rt = rt
        self.out: list[Any] = []
        self.finished: Outcome | None = None

    def on_input(self, batch: Sequence[Any]) -> None:
        for item in batch:
            if item == "end":
                self.rt.end("run complete")
            elif item == "crash":
                raise ZeroDivisionError("boom")
            self.out.append(item)

    def finish(self, end: Outcome) -> int:
        self.finished = end
        return 0 if end.status == "run complete" else EXIT_RUNTIME


def make(**kw: Any) -> tuple[Runtime, Service]:
    rt = Runtime("toy", RunSpec(peer_timeout=1.0), stop=StopFlag(), **kw)
    rt.max_wait = 0.005
    return rt, Service(rt)


def test_routes_hand_each_batch_in_order_and_the_end_of_the_run_ends_the_loop() -> None:
    rt, svc = make()
    a = FakeLink(rt, [1, 2], [3], pipe=True)
    b = FakeLink(rt, ["x"])
    rt.route(a, svc.on_input)
    rt.route(b, svc.on_input)
    b.put("late")
    a.put("end", 4)  # the rest of the batch and of the pass is still handed on; nothing after it
    a.put("never")
    assert rt.serve(svc.finish) == 0
    assert svc.out == [1, 2, "x", 3, "late", "end", 4]  # a pass hands each link's batch, in route order
    assert a.batches == [["never"]]
    assert svc.finished == Outcome("run complete", False, None) and svc.finished.reason == "run complete"
    assert a.closed and b.closed  # the links are closed at the end


def test_timers_fire_on_their_grid_and_a_handler_can_move_its_due_time() -> None:
    clock = Clock()
    rt, svc = make(clock=clock)
    fired: list[float] = []
    rt.every(1.0, lambda now: fired.append(now), first=101.0)

    def step(now: float) -> float:
        clock.t += 0.25
        if clock.t >= 103.0:
            rt.end("run complete")
        return now + 0.25
    stepper = rt.timer(step)
    assert stepper.due == 0.0  # at once
    rt.serve(svc.finish)
    assert fired == [101.0, 102.0]
    assert runtime.next_due(1.0, 1.5, 1.0) == 2.0 and runtime.next_due(1.0, 3.5, 1.0) == 4.5  # a period behind


def test_the_stop_flag_ends_the_loop_cleanly() -> None:
    rt, svc = make()
    rt.route(FakeLink(rt, [1]), svc.on_input)
    rt.every(0.001, lambda now: rt.stop.set())
    assert rt.serve(svc.finish) == EXIT_RUNTIME
    assert svc.out == [1] and svc.finished == Outcome(None, True, None) and svc.finished.reason == "signal"


def test_sigterm_sets_the_stop_flag_and_ends_the_loop_cleanly() -> None:
    saved = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        rt = Runtime("toy", RunSpec())  # its own flag, set by SIGINT / SIGTERM
        svc = Service(rt)
        rt.every(0.01, lambda now: os.kill(os.getpid(), signal.SIGTERM), first=rt.clock() + 0.01)
        assert rt.serve(svc.finish) == EXIT_RUNTIME
        assert svc.finished == Outcome(None, True, None) and rt.stop.signal == signal.SIGTERM
    finally:
        for sig, handler in saved.items():
            signal.signal(sig, handler)


def test_a_lost_peer_ends_the_run_with_the_record_written_and_exit_code_peer() -> None:
    def main(argv: list[str] | None) -> int:
        rt, svc = make()
        rt.watch(PeerWatch(0.02, "the peer never spoke", "the peer went silent", "is it running?"))
        main.svc = svc  # type: ignore[attr-defined]
        return rt.serve(svc.finish)
    assert run_service("toy", main) == EXIT_PEER
    end = main.svc.finished  # type: ignore[attr-defined]
    assert end.status is None and end.reason == "error"
    assert end.failure == "the peer never spoke for 0.02 s (is it running?)"
    with pytest.raises(PeerError, match="never spoke"):
        rt, _ = make()
        rt.watch(PeerWatch(0.0, "the peer never spoke", "silent"))
        rt.run()


def test_a_watch_that_waits_for_the_first_word_is_unbounded_until_then() -> None:
    watch = PeerWatch(0.01, "never", "silent", after_first=True)
    watch.check(watch.last + 1.0)  # not heard yet: no bound
    watch.seen(0.0)
    with pytest.raises(PeerError, match=r"silent for 0\.01 s"):
        watch.check(1.0)


def test_a_crashing_handler_shuts_down_cleanly_with_the_record_and_exit_code_runtime(
        capsys: pytest.CaptureFixture[str]) -> None:
    links: list[FakeLink] = []
    closed: list[str] = []

    def main(argv: list[str] | None) -> int:
        rt, svc = make()
        links.append(FakeLink(rt, [1, "crash", 2]))
        rt.route(links[0], svc.on_input)
        rt.closing(lambda: closed.append("session"))
        main.svc = svc  # type: ignore[attr-defined]
        return rt.serve(svc.finish)
    assert run_service("toy", main) == EXIT_RUNTIME
    end = main.svc.finished  # type: ignore[attr-defined]
    assert end.failure == "unexpected ZeroDivisionError: boom"
    assert main.svc.out == [1]  # type: ignore[attr-defined]
    assert links[0].closed and closed == ["session"]
    assert "[toy] error: unexpected ZeroDivisionError: boom" in capsys.readouterr().err


def test_handler_events_are_logged_once_in_order(capsys: pytest.CaptureFixture[str]) -> None:
    rt, svc = make()
    events: list[str] = ["before the start"]
    rt.events(events)

    def add(batch: Sequence[Any]) -> None:
        events.extend(f"event {x}" for x in batch)
        if 3 in batch:
            rt.end("run complete")
    rt.route(FakeLink(rt, [1, 2], [3]), add)
    rt.serve(svc.finish)
    err = capsys.readouterr().err
    assert "before the start" not in err
    assert err.count("[toy] event 1\n") == 1 and err.index("event 2") < err.index("event 3")


def test_a_link_with_a_delay_line_bounds_the_wait() -> None:
    rt, svc = make()
    rt.max_wait = 10.0
    link = FakeLink(rt)
    link.due_in = lambda: 0.0  # type: ignore[attr-defined]
    rt.route(link, svc.on_input)
    rt.every(0.0, lambda now: rt.end("run complete") if link.calls >= 3 else None)
    assert rt.serve(svc.finish) == 0  # would wait 10 s per pass without the delay line's bound


# -- the four service modules, driven in process: fake Zenoh, fake input links -------------------
DURATION = 0.02  #: s: a run of a few ticks
K = keys()


class FakeZenoh:
    """Stands in for bridge.links' Zenoh side in a service module: inputs by key (batches handed
    out one per pass, ``[]`` for a pass with nothing), publishers recording what is put."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch, module: Any, inputs: dict[str, list[list[Any]]]) -> None:
        self.inputs = inputs
        self.puts: dict[str, list[bytes]] = {}
        self.listeners: dict[str, Any] = {}
        for name, fake in (("ZenohLink", self.link), ("open_zenoh", lambda ns, rt: None),
                           ("publisher", self.publisher), ("listen", self.listen)):
            if hasattr(module, name):
                monkeypatch.setattr(module, name, fake)

    def link(self, session: Any, key: str, rt: Runtime, line: Any = None) -> FakeLink:
        return FakeLink(rt, *self.inputs.get(key, []))

    def publisher(self, session: Any, key: str) -> Any:
        return self.puts.setdefault(key, []).append

    def listen(self, session: Any, key: str, rt: Runtime, on_sample: Any) -> None:
        self.listeners[key] = on_sample


class Sample:
    """A Zenoh sample as a subscriber's callback sees it."""

    def __init__(self, key: str, data: bytes) -> None:
        self.key_expr, self.data = key, data
        self.payload = self

    def to_bytes(self) -> bytes:
        return self.data


def mav_link(monkeypatch: pytest.MonkeyPatch, module: Any, batches: list[list[bytes]]) -> None:
    """The module's MAVLink input link: the datagrams of ``batches``, parsed by its own connection."""
    monkeypatch.setattr(module, "MavLink", lambda conn: FakeLink(
        None, *[[m for d in batch for m in conn.codec.parse(d)] for batch in batches]))  # type: ignore[arg-type]


def state_datagram(cfg: Config, tick: int = 0) -> bytes:
    return MavCodec(mav.PLANT).pack(*mav.state_messages(StateMsg(tick, 0, hover_state()), cfg.sim.dt_us))


def end_datagram(cfg: Config) -> bytes:
    n = ticks_for(cfg, DURATION)
    return MavCodec(mav.PLANT).pack(*mav.control_messages(ControlMsg(n, CONTROL_COMPLETE, n)))


def udp_sink() -> tuple[socket.socket, str]:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(5.0)
    return s, f"udpout:127.0.0.1:{s.getsockname()[1]}"


def flags(out: Path, *more: str) -> list[str]:
    return ["--insecure", "--run-mode", "lockstep", "--duration", repr(DURATION), "--out", str(out), *more]


def test_the_position_service_answers_a_state_and_ends_on_the_plants_word(tmp_path: Path, cfg: Config,
                                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    from position_ctrl import node
    n = ticks_for(cfg, DURATION)
    zen = FakeZenoh(monkeypatch, node, {K.state: [[encode(StateMsg(0, 0, hover_state()))]],
                                        K.control: [[], [encode(ControlMsg(n, CONTROL_COMPLETE, n))]]})
    assert node.main(flags(tmp_path)) == 0
    (ref,) = [decode(d, Prediction) for d in zen.puts[K.reference]]
    assert ref.tick == 0
    record = json.loads((tmp_path / "position.json").read_text())
    assert record["solves"] == 1 and json.loads(zen.puts[K.metric("position")][0]) == record


def test_the_attitude_service_commands_the_plant_and_ends_on_its_word(tmp_path: Path, cfg: Config,
                                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    from attitude_ctrl import node
    N = cfg.position.N
    ref = Prediction(0, 0, cfg.position.h, hover_state(), np.tile(hover_state(), (N + 1, 1)),
                     np.tile(quadrotor.hover_control(cfg.airframe), (N, 1)), 1.0)
    zen = FakeZenoh(monkeypatch, node, {K.reference: [[encode(ref)]]})
    mav_link(monkeypatch, node, [[state_datagram(cfg)], [], [end_datagram(cfg)]])
    sink, plant = udp_sink()
    with sink:
        assert node.main(flags(tmp_path, "--mavlink-listen", "udpin:127.0.0.1:0", "--mavlink-plant", plant)) == 0
        msgs = MavCodec(mav.ATTITUDE_CTRL).parse(sink.recv(65535))
    (cmd,) = mav.actuators_from_messages(msgs, cfg.airframe.omega_max, cfg.sim.dt_us)
    assert cmd.tick == 0
    record = json.loads((tmp_path / "attitude.json").read_text())
    assert record["commands"] == record["references"] == 1 and (tmp_path / "attitude.npz").exists()
    assert zen.puts[K.metric("attitude")] and zen.puts[K.gcs_down]  # the summary; the vehicle's status


def test_the_bridge_relays_telemetry_and_exits_0_once_the_plant_completed(tmp_path: Path, cfg: Config,
                                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    from bridge import gateway
    zen = FakeZenoh(monkeypatch, gateway, {})
    mav_link(monkeypatch, gateway, [[state_datagram(cfg)], [end_datagram(cfg)]])
    listen = zen.listen

    def stages_report(session: Any, key: str, rt: Runtime, on_sample: Any) -> None:
        listen(session, key, rt, on_sample)
        if key == K.metrics_all:  # the stages' statistics are in before the end: no wait for them
            for who in ("attitude", "position"):
                on_sample(Sample(K.metric(who), json.dumps({"service": who}).encode()))
    monkeypatch.setattr(gateway, "listen", stages_report)
    assert gateway.main(flags(tmp_path, "--mavlink-listen", "udpin:127.0.0.1:0")) == 0
    assert [decode(d, StateMsg).tick for d in zen.puts[K.state]] == [0]
    assert len(zen.puts[K.control]) == 3  # the plant's word, relayed to the stages
    record = json.loads((tmp_path / "bridge.json").read_text())
    assert record["status"] == RUN_COMPLETE and record["relayed"] == 1
    assert record["stages_heard"] == ["attitude", "position"]


def test_the_plant_service_steps_on_each_command_to_the_end_of_the_run(tmp_path: Path, cfg: Config,
                                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    from plant import node
    sink, attitude = udp_sink()
    sink.setblocking(False)
    hover = quadrotor.hover_speeds(cfg.airframe)
    reader = MavCodec(mav.ATTITUDE_CTRL)
    writer = MavCodec(mav.ATTITUDE_CTRL)

    class Attitude(FakeLink):
        """Answers every state the plant sends with a hover command (the attitude stage's part)."""

        def __init__(self, conn: Any) -> None:
            super().__init__(None)  # type: ignore[arg-type]
            self.conn = conn

        def fileno(self) -> int:
            return sink.fileno()

        def recv(self) -> Sequence[Any]:
            out: list[Any] = []
            while True:
                try:
                    data = sink.recv(65535)
                except BlockingIOError:
                    return out
                for st in mav.states_from_messages(reader.parse(data), cfg.sim.dt_us):
                    cmd = ActuatorMsg(st.tick, 0, 0, hover)
                    out += self.conn.codec.parse(writer.pack(*mav.actuator_messages(
                        cmd, cfg.airframe.omega_max, cfg.sim.dt_us, lockstep=True)))
    monkeypatch.setattr(node, "MavLink", Attitude)
    with sink:
        rc = node.main(flags(tmp_path, "--mavlink-listen", "udpin:127.0.0.1:0", "--mavlink-attitude", attitude,
                             "--mavlink-telemetry", "none"))
    assert rc == 0
    record = json.loads((tmp_path / "plant.json").read_text())
    assert record["complete"] and record["ticks"] == ticks_for(cfg, DURATION) and record["failure"] is None
    assert record["commands"] == ticks_for(cfg, DURATION) // cfg.ticks_a
    assert np.load(tmp_path / "plant.npz")["X"].shape[0] == record["ticks"] + 1


def _spin(seconds: float) -> None:
    end = time.thread_time() + seconds
    while time.thread_time() < end:
        pass


def test_a_handler_that_computes_too_long_is_a_stall_of_the_service_not_the_host() -> None:
    rt, svc = make()

    def slow(batch: Sequence[Any]) -> None:
        if "slow" in batch:
            _spin(0.25)
        svc.on_input(batch)
    rt.route(FakeLink(rt, [1], ["slow"], [2], ["end"]), slow)
    assert rt.serve(svc.finish) == 0
    stalls = rt.host_record()["stalls"]
    assert stalls["count"] >= 1 and stalls["stall_s"] == host.STALL_S  # (a loaded host may add its own)
    worst = stalls["worst"]
    assert worst["where"].endswith("slow") and worst["wall_s"] >= 0.25 and worst["thread_cpu_s"] >= 0.249


def test_a_loop_that_does_not_run_is_a_stall_of_the_host() -> None:
    """A handler blocked in the kernel (here: sleeping) for longer than the stall bound: its threads
    ran no CPU in it, which is how a loop the host did not run looks from inside."""
    rt, svc = make()

    def blocked(batch: Sequence[Any]) -> None:
        time.sleep(0.25)
        svc.on_input(batch)
    rt.route(FakeLink(rt, ["end"]), blocked)
    rt.serve(svc.finish)
    worst = rt.host_record()["stalls"]["worst"]
    assert worst["where"].endswith("blocked") and worst["wall_s"] >= 0.25 and worst["process_cpu_s"] < 0.1
    assert host.stall_cause(worst) == "host"


def test_a_loop_waiting_on_another_thread_of_its_own_is_not_the_hosts_stall() -> None:
    rt, svc = make()
    done = threading.Event()

    def worker() -> None:  # holds the GIL in pure Python most of the time
        _spin(0.25)
        done.set()

    def waits(batch: Sequence[Any]) -> None:
        t = threading.Thread(target=worker)
        t.start()
        done.wait()
        svc.on_input(batch)
    rt.route(FakeLink(rt, ["end"]), waits)
    rt.serve(svc.finish)
    worst = rt.host_record()["stalls"]["worst"]
    assert worst["where"].endswith("waits") and worst["process_cpu_s"] - worst["thread_cpu_s"] >= 0.24


def test_a_timer_and_a_late_wake_up_are_named_in_the_stall() -> None:
    rt, svc = make()
    rt.every(0.001, lambda now: time.sleep(0.25), first=0.0)  # a stalling timer, named after its function
    rt.route(FakeLink(rt, [1]), svc.on_input)
    rt.every(0.001, lambda now: rt.end("run complete") if rt.stalls.count else None)
    rt.serve(svc.finish)
    assert rt.stalls.worst is not None and "lambda" in rt.stalls.worst["where"]


def test_stall_causes() -> None:
    def worst(wall: float, thread: float, process: float) -> dict[str, Any]:
        return {"where": "select", "wall_s": wall, "thread_cpu_s": thread, "process_cpu_s": process, "at_s": 1.0}
    assert host.stall_cause(worst(0.3, 0.29, 0.3)) == "service"  # its own code ran
    assert host.stall_cause(worst(0.3, 0.01, 0.28)) == "thread"  # another thread of it ran (the GIL)
    assert host.stall_cause(worst(0.3, 0.001, 0.002)) == "host"  # nothing of it ran
    assert host.stall_cause(worst(0.3, 0.1, 0.1)) == "host"  # ran a third of the time: the host ran it too little

"""The service loop (foundation.runtime) in process, with fake links: routing, timers, the end of
the run, stop, peer loss and a crashing handler (each ends with the record written and the
exit code :func:`foundation.service.run_service` gives)."""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

import pytest

from foundation import runtime
from foundation.errors import EXIT_PEER, EXIT_RUNTIME, PeerError
from foundation.runargs import RunSpec
from foundation.runtime import Outcome, Runtime
from foundation.service import PeerWatch, StopFlag, run_service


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
        rt, svc = make()
        rt.watch(PeerWatch(0.0, "the peer never spoke", "silent"))
        rt.run()


def test_a_watch_that_waits_for_the_first_word_is_unbounded_until_then() -> None:
    watch = PeerWatch(0.01, "never", "silent", after_first=True)
    watch.check(watch.last + 1.0)  # not heard yet: no bound
    watch.seen(0.0)
    with pytest.raises(PeerError, match="silent for 0.01 s"):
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

"""The host's floor for the 500 Hz loop: a plain UDP ping-pong on loopback, measured in the same run.

Two processes: the pinger sleeps to each 2 ms deadline (as the plant does), sends a 64-byte
datagram and waits for its echo; the other echoes. The round trip is the least a state and its
command can cost on this host at this moment, so ``quadcascade bench-wire`` prints every case's
latency as a ratio to it (``quadcascade.bench.floor_ratios``): the host's speed moves by 2-3x within an hour, a
ratio taken within one run does not.

* Python (this module, ``python -m quadcascade.floor echo | ping PORT COUNT PERIOD_US``): the
  pinger waits in ``select`` on its socket until the deadline, like the service loop;
* C (``floor.c`` beside this module), where ``gcc`` is present: compiled into a temporary folder
  at run time, the pinger sleeps with ``clock_nanosleep`` to each deadline.

Each pinger prints one round trip per line (ns); the echo ends on an empty datagram.
"""

from __future__ import annotations

import select
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from foundation.stats import summary

PERIOD_US = 2000  #: the loop's period (h_a)
PAYLOAD = 64  #: bytes per datagram
SOURCE = Path(__file__).with_name("floor.c")


def echo() -> int:
    """Echo every datagram on 127.0.0.1 (the port printed first) until an empty one."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        print(s.getsockname()[1], flush=True)
        while True:
            data, peer = s.recvfrom(2048)
            if not data:
                return 0
            s.sendto(data, peer)


def ping(port: int, count: int, period_us: int) -> int:
    """``count`` round trips, one every ``period_us`` (sleeping in ``select`` to each deadline); ns per line."""
    msg, period, to = b"q" * PAYLOAD, period_us / 1e6, ("127.0.0.1", port)
    clock, perf = time.monotonic, time.perf_counter_ns
    out = []
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.settimeout(1.0)  # a lost echo: skipped after 1 s
        due = clock()
        for _ in range(count):
            due += period
            wait = due - clock()
            if wait > 0:
                select.select([s], [], [], wait)
            t0 = perf()
            s.sendto(msg, to)
            try:
                if len(s.recv(2048)) == PAYLOAD:
                    out.append(perf() - t0)
            except TimeoutError:
                pass
        s.sendto(b"", to)
    print("\n".join(map(str, out)), flush=True)
    return 0


def _pair(echo_cmd: Sequence[str], ping_cmd: Sequence[str], count: int, timeout: float) -> list[float]:
    """Run an echo and a pinger (``ping_cmd`` + port, count, period); the round trips in ms."""
    with subprocess.Popen(list(echo_cmd), stdout=subprocess.PIPE, text=True) as e:
        try:
            assert e.stdout is not None
            port = e.stdout.readline().strip()
            r = subprocess.run([*ping_cmd, port, str(count), str(PERIOD_US)], capture_output=True, text=True,
                               timeout=timeout, check=True)
            e.wait(timeout=5.0)
        finally:
            if e.poll() is None:
                e.kill()
    return [int(line) / 1e6 for line in r.stdout.split()]


def measure(seconds: float) -> dict[str, Any]:
    """The floor over ``seconds`` of 500 Hz round trips: ``{"python": summary, "c": summary | None,
    "c_skipped": why (or absent)}`` (ms)."""
    count = max(1, round(seconds * 1e6 / PERIOD_US))
    timeout = seconds * 3 + 30.0
    py = [sys.executable, "-m", "quadcascade.floor"]
    res: dict[str, Any] = {"python": summary(_pair([*py, "echo"], [*py, "ping"], count, timeout)), "c": None}
    gcc = shutil.which("gcc")
    if gcc is None:
        res["c_skipped"] = "no gcc on PATH"
        return res
    with tempfile.TemporaryDirectory(prefix="quadcascade-floor-") as tmp:
        exe = str(Path(tmp) / "floor")
        cc = subprocess.run([gcc, "-O2", "-o", exe, str(SOURCE)], capture_output=True, text=True)
        if cc.returncode != 0:
            res["c_skipped"] = f"gcc failed: {cc.stderr.strip()[-300:]}"
            return res
        res["c"] = summary(_pair([exe, "echo"], [exe, "ping"], count, timeout))
    return res


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if args == ["echo"]:
        return echo()
    if len(args) == 4 and args[0] == "ping":
        return ping(int(args[1]), int(args[2]), int(args[3]))
    print("usage: python -m quadcascade.floor echo | ping PORT COUNT PERIOD_US", file=sys.stderr)
    return 2


if __name__ == "__main__":
    raise SystemExit(main())

"""``quadcascade bench-memory``: the services' memory over a long realtime run (a benchmark, not a test).

It flies a realtime hover with the services as processes and samples each service's resident
set size (``VmRSS`` of ``/proc/<pid>/status``) every ``--every`` seconds of wall time. It prints
the RSS after the warm-up (``--warmup`` s, the solvers built and the first solves done), at the
end, the growth in between and the growth rate, per service. The plant streams its record to
disk (``foundation.record``), so its RSS should stay flat however long the run.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any, TextIO

from foundation.runargs import RunSpec
from foundation.stats import summary


def rss_kb(pid: int) -> int | None:
    """Resident set size of a process, kB (None if it is gone)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except (OSError, ValueError):
        return None
    return None


def measure(duration: float, out: Path, every: float = 1.0, warmup: float = 10.0,
            scenario: str = "hover") -> dict[str, Any]:
    """Fly ``duration`` s in realtime and sample every service's RSS; the figures as plain data."""
    from quadcascade.launch import Launcher

    spec = RunSpec(scenario=scenario, mode="realtime", duration=duration)
    samples: dict[str, list[tuple[float, int]]] = {}
    with Launcher(spec, out) as launcher:
        t0 = time.monotonic()
        deadline = t0 + 120.0 + 2 * duration
        while time.monotonic() < deadline and launcher.procs["bridge"].poll() is None:
            now = time.monotonic() - t0
            for s, p in launcher.procs.items():
                kb = rss_kb(p.pid)
                if kb is not None:
                    samples.setdefault(s, []).append((now, kb))
            time.sleep(every)
    plant_json = json.loads((out / "plant.json").read_text()) if (out / "plant.json").exists() else {}
    clock_wall = float(plant_json.get("wall_s") or duration)
    result: dict[str, Any] = {"duration_s": duration, "every_s": every, "warmup_s": warmup,
                              "complete": plant_json.get("complete", False), "services": {}}
    for s, rows in samples.items():
        end_t = rows[-1][0]
        start = next((kb for t, kb in rows if t >= end_t - clock_wall + warmup), rows[0][1])
        after = [kb for t, kb in rows if t >= end_t - clock_wall + warmup]
        result["services"][s] = {
            "rss_after_warmup_mb": start / 1024, "rss_end_mb": rows[-1][1] / 1024,
            "rss_max_mb": max(kb for _, kb in rows) / 1024,
            "growth_mb": (rows[-1][1] - start) / 1024,
            "growth_mb_per_min": (rows[-1][1] - start) / 1024 / max((clock_wall - warmup) / 60, 1e-9),
            "rss_mb": summary(kb / 1024 for kb in after)}
    return result


def format_table(r: dict[str, Any]) -> str:
    lines = [f"realtime hover, {r['duration_s']:g} s (RSS sampled every {r['every_s']:g} s; growth from "
             f"{r['warmup_s']:g} s on){'' if r['complete'] else '  -- the run did NOT complete'}",
             f"{'service':<10} {'after warm-up':>14} {'end':>9} {'max':>9} {'growth':>9} {'per minute':>11}"]
    for s, v in r["services"].items():
        lines.append(f"{s:<10} {v['rss_after_warmup_mb']:>11.1f} MB {v['rss_end_mb']:>6.1f} MB "
                     f"{v['rss_max_mb']:>6.1f} MB {v['growth_mb']:>+6.2f} MB {v['growth_mb_per_min']:>+8.3f} MB")
    return "\n".join(lines)


def add_parser(sub: Any) -> None:
    p = sub.add_parser("bench-memory", help="the services' memory over a long realtime hover (benchmark)")
    p.add_argument("--duration", type=float, default=600.0, help="seconds to fly (default 600)")
    p.add_argument("--every", type=float, default=1.0, help="sampling period, s")
    p.add_argument("--warmup", type=float, default=10.0, help="growth is measured from this many seconds on")
    p.add_argument("--out", type=Path, default=Path("results") / "bench-memory")
    p.add_argument("--json", action="store_true")


def main(ns: argparse.Namespace, out: TextIO) -> int:
    r = measure(ns.duration, ns.out, ns.every, ns.warmup)
    out.write((json.dumps(r) if ns.json else format_table(r)) + "\n")
    return 0 if r["complete"] else 4

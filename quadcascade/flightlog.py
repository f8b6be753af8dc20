"""The flight logs in the field's formats (docs/logs.md): ``flight.mcap`` written, either kind summarised.

:func:`write_mcap` turns what a distributed run's services recorded (``plant.npz``,
``attitude.npz``, ``position.npz``, the realtime hop records, the events and the verdict) into
``flight.mcap`` through the Foxglove SDK's MCAP writer, at the end of the run (not on the loop).
Every message's log time is its tick (``tick * dt``, in ns from 0), so two lockstep runs of one
seed write the same messages. The 3D topics use Foxglove's own schemas (protobuf: PoseInFrame,
FrameTransform, SceneUpdate, Log), the numbers to plot JSON schemas (Foxglove and PlotJuggler
read both). The ground-station log ``flight.tlog`` is the bridge's (:mod:`bridge.tlog`).

:func:`summary` is ``quadcascade log FILE``: a ``.tlog`` read with pymavlink's own log reader
(message types, counts, rates, duration), an ``.mcap`` with the ``mcap`` package's reader
(channels, schemas, counts, time span).
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from foundation.config import Config
from foundation.errors import UsageError
from foundation.state import NX, P, Q, V, W
from quadcascade.result import RunResult

MCAP = "flight.mcap"  #: the time-series log's name in the results folder
TLOG = "flight.tlog"  #: the bridge's ground-station log (bridge.tlog.TLOG)
NED = "ned"  #: the world frame (NED, z down: docs/conventions.md)
BODY = "body"  #: the vehicle's frame (FRD)
WORLD = "world"  #: a z-up frame over NED, so a 3D view shows the vehicle upright
#: topics of flight.mcap (docs/logs.md)
TOPICS = ("/tf", "/vehicle/pose", "/vehicle/state", "/setpoint", "/position/prediction", "/position/prediction/path",
          "/attitude/command", "/plant/motors", "/latency", "/events")

_VEC3 = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}}
_BASE = {"tick": {"type": "integer", "description": "plant tick (tick * dt = simulation time)"},
         "t": {"type": "number", "description": "simulation time, s"}}


def _schema(title: str, props: dict[str, Any]) -> dict[str, Any]:
    return {"title": title, "type": "object", "properties": {**_BASE, **props}}


SCHEMAS: dict[str, dict[str, Any]] = {
    "/vehicle/state": _schema("quadcascade.State", {
        "position": {**_VEC3, "description": "m, world NED"}, "velocity": {**_VEC3, "description": "m/s, world NED"},
        "attitude": {"type": "object", "description": "quaternion body FRD -> NED, and ZYX Euler angles (rad)",
                     "properties": {k: {"type": "number"} for k in ("w", "x", "y", "z", "roll", "pitch", "yaw")}},
        "rates": {**_VEC3, "description": "body rates, rad/s, FRD"}}),
    "/setpoint": _schema("quadcascade.Setpoint", {"position": {**_VEC3, "description": "m, world NED"},
                                                  "yaw": {"type": "number", "description": "rad"}}),
    "/position/prediction": _schema("quadcascade.Prediction", {
        "h": {"type": "number", "description": "sample time h_p, s"},
        "solve_ms": {"type": "number"}, "flags": {"type": "integer", "description": "PREDICTION_* bits, 0: converged"},
        "position": {"type": "array", "items": _VEC3, "description": "predicted positions, k h after t, m NED"},
        "velocity": {"type": "array", "items": _VEC3}}),
    "/attitude/command": _schema("quadcascade.Command", {
        "thrust": {"type": "number", "description": "N, along body -z, before the mixer's saturation"},
        "torque": {**_VEC3, "description": "N m, body FRD"}}),
    "/plant/motors": _schema("quadcascade.Motors", {
        "omega": {"type": "array", "items": {"type": "number"},
                  "description": "motor speeds held over the step, rad/s"},
        "omega_max": {"type": "number"}, "saturation": {"type": "number", "description": "max(omega) / omega_max"}}),
    "/latency": _schema("quadcascade.Latency", {
        "control_us": {"type": "number", "description": "state stamped -> its command decoded at the plant"},
        "attitude_arrive_us": {"type": "number"}, "attitude_compute_us": {"type": "number"}}),
}

class LogError(UsageError):
    """A log ``quadcascade log`` cannot summarise: one line, exit code 2."""


_TICK = re.compile(r"\btick (\d+)")
_TIME = re.compile(r"\bt = (\d+(?:\.\d+)?) s")


def _vec(a: Sequence[float]) -> dict[str, float]:
    return {"x": float(a[0]), "y": float(a[1]), "z": float(a[2])}


def euler(q: np.ndarray) -> np.ndarray:
    """(n, 3) roll, pitch, yaw (ZYX, rad) of (n, 4) quaternions (w, x, y, z)."""
    w, x, y, z = q.T
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.column_stack([roll, pitch, yaw])


def _load(path: Path) -> dict[str, np.ndarray] | None:
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: np.asarray(z[k]) for k in z.files}
    except (OSError, ValueError):
        return None


def event_tick(text: str, dt: float, last: int) -> int:
    """The tick an event line names (``tick N`` or ``t = S s``); ``last`` (the end) if it names none."""
    m = _TICK.search(text)
    if m:
        return int(m.group(1))
    m = _TIME.search(text)
    return round(float(m.group(1)) / dt) if m else last


class _Writer:
    """flight.mcap being written: one Foxglove context of its own (nothing else logs into it)."""

    def __init__(self, path: Path) -> None:
        import foxglove
        from foxglove import channels

        self.fx = foxglove
        self.ctx = foxglove.Context()
        self.mcap = foxglove.open_mcap(path, allow_overwrite=True, context=self.ctx)
        self.counts: dict[str, int] = {}
        ctx = self.ctx
        self.typed = {"/tf": channels.FrameTransformChannel("/tf", context=ctx),
                      "/vehicle/pose": channels.PoseInFrameChannel("/vehicle/pose", context=ctx),
                      "/position/prediction/path": channels.SceneUpdateChannel("/position/prediction/path",
                                                                               context=ctx),
                      "/events": channels.LogChannel("/events", context=ctx)}
        self.json = {topic: foxglove.Channel(topic, context=ctx, message_encoding="json", schema=foxglove.Schema(
            name=s["title"], encoding="jsonschema", data=json.dumps(s).encode())) for topic, s in SCHEMAS.items()}

    def log(self, topic: str, msg: Any, ns: int) -> None:
        ch: Any = self.json.get(topic) or self.typed[topic]
        ch.log(msg, log_time=ns)
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def close(self) -> None:
        self.mcap.close()


def write_mcap(path: Path, r: RunResult, folder: Path, events: Iterable[str] = (),
               verdict: dict[str, Any] | None = None) -> dict[str, int]:
    """``flight.mcap`` of the run ``r`` (and the stages' records in ``folder``); its message counts by topic."""
    from foxglove.messages import (
        Color,
        FrameTransform,
        LinePrimitive,
        Log,
        LogLevel,
        Point3,
        Pose,
        PoseInFrame,
        Quaternion,
        SceneEntity,
        SceneUpdate,
        Timestamp,
        Vector3,
    )

    cfg: Config = r.config
    dt_ns = cfg.sim.dt_us * 1000
    ticks = np.asarray(r.ticks, dtype=np.int64)
    X = np.asarray(r.X)
    last = int(ticks[-1]) if len(ticks) else 0
    w = _Writer(path)
    try:
        def stamp(tick: int) -> Timestamp:
            return Timestamp.from_epoch_secs(tick * dt_ns / 1e9)

        # NED seen from a z-up world: x_w = y_n, y_w = x_n, z_w = -z_n (a half turn about (1, 1, 0)/sqrt 2)
        w.log("/tf", FrameTransform(timestamp=stamp(0), parent_frame_id=WORLD, child_frame_id=NED,
                                    translation=Vector3(x=0, y=0, z=0),
                                    rotation=Quaternion(x=math.sqrt(0.5), y=math.sqrt(0.5), z=0, w=0)), 0)
        rpy = euler(X[:, Q])
        p_ref, yaw_ref = _setpoint(r)
        for i, k in enumerate(ticks.tolist()):
            x, ns = X[i], k * dt_ns
            ts = stamp(k)
            pos, quat = Vector3(x=x[0], y=x[1], z=x[2]), Quaternion(w=x[6], x=x[7], y=x[8], z=x[9])
            w.log("/tf", FrameTransform(timestamp=ts, parent_frame_id=NED, child_frame_id=BODY, translation=pos,
                                        rotation=quat), ns)
            w.log("/vehicle/pose", PoseInFrame(timestamp=ts, frame_id=NED, pose=Pose(position=pos, orientation=quat)),
                  ns)
            w.log("/vehicle/state", {"tick": k, "t": k * dt_ns / 1e9, "position": _vec(x[P]), "velocity": _vec(x[V]),
                                     "attitude": {"w": x[6], "x": x[7], "y": x[8], "z": x[9], "roll": rpy[i, 0],
                                                  "pitch": rpy[i, 1], "yaw": rpy[i, 2]},
                                     "rates": _vec(x[W])}, ns)
            w.log("/setpoint", {"tick": k, "t": k * dt_ns / 1e9, "position": _vec(p_ref[i]),
                                "yaw": float(yaw_ref[i])}, ns)
        omega_max = cfg.airframe.omega_max
        for i, om in enumerate(np.asarray(r.omega)):
            k = int(ticks[i])
            w.log("/plant/motors", {"tick": k, "t": k * dt_ns / 1e9, "omega": [float(v) for v in om],
                                    "omega_max": omega_max, "saturation": float(np.max(om)) / omega_max}, k * dt_ns)
        att = _load(folder / "attitude.npz")
        if att is not None:
            for k, u in zip(att["ticks"].tolist(), att["U"], strict=True):
                w.log("/attitude/command", {"tick": k, "t": k * dt_ns / 1e9, "thrust": float(u[0]),
                                            "torque": _vec(u[1:4])}, k * dt_ns)
        pos_rec = _load(folder / "position.npz")
        if pos_rec is not None:
            for k, h, ms, fl, Xp in zip(pos_rec["ticks"].tolist(), pos_rec["h"], pos_rec["solve_ms"],
                                        pos_rec["flags"].tolist(), pos_rec["X"].reshape(len(pos_rec["ticks"]), -1, NX),
                                        strict=True):
                ns = k * dt_ns
                w.log("/position/prediction", {"tick": k, "t": ns / 1e9, "h": float(h), "solve_ms": float(ms),
                                               "flags": fl, "position": [_vec(p) for p in Xp[:, P]],
                                               "velocity": [_vec(v) for v in Xp[:, V]]}, ns)
                w.log("/position/prediction/path", SceneUpdate(entities=[SceneEntity(
                    timestamp=stamp(k), frame_id=NED, id="prediction", lines=[LinePrimitive(
                        thickness=0.02, color=Color(r=0.1, g=0.6, b=1.0, a=1.0),
                        points=[Point3(x=p[0], y=p[1], z=p[2]) for p in Xp[:, P]])])]), ns)
        for row in latencies(folder):
            k = int(row["tick"])
            w.log("/latency", {**row, "t": k * dt_ns / 1e9}, k * dt_ns)
        lines = [(event_tick(e, cfg.sim.dt, last), str(e)) for e in events]
        if verdict is not None:
            kinds = [str(x.get("kind")) for x in verdict.get("reasons", []) if isinstance(x, dict)]
            lines.append((last, "verdict " + ("ok" if verdict.get("ok") else "NOT ok: " + ", ".join(kinds))))
        for k, text in sorted(lines, key=lambda kv: kv[0]):
            bad = text.startswith("verdict NOT") or "failsafe" in text
            w.log("/events", Log(timestamp=stamp(k), level=LogLevel.Error if bad else LogLevel.Info, message=text,
                                 name="quadcascade"), k * dt_ns)
    finally:
        w.close()
    return dict(sorted(w.counts.items()))


def _setpoint(r: RunResult) -> tuple[np.ndarray, np.ndarray]:
    from foundation import scenarios

    _, yaw = scenarios.get(r.scenario).setpoint(np.asarray(r.t, dtype=float))
    # the positions the run flew to (a ground station's set points included, quadcascade.recorder.steered);
    # the yaw the scenario's (a ground station's yaw is in position.json's setpoints)
    return np.asarray(r.P_ref, dtype=float).reshape(-1, 3), np.asarray(yaw).reshape(-1)


def latencies(folder: Path) -> list[dict[str, float]]:
    """Per command, what the services timed (foundation.hops): the plant's control latency (state stamped ->
    its command decoded, realtime) and the attitude stage's arrival and compute times (both clocks)."""
    rows: dict[int, dict[str, float]] = {}
    plant, att = _load(folder / "plant.in.hops.npz"), _load(folder / "attitude.hops.npz")
    if plant is not None and {"tick", "arrive", "decode"} <= set(plant):
        for k, arrive, dec in zip(plant["tick"].tolist(), plant["arrive"], plant["decode"], strict=True):
            rows.setdefault(int(k), {"tick": int(k)})["control_us"] = float(arrive + dec)  # a re-sent tick: the last
    if att is not None and {"tick", "arrive", "compute"} <= set(att):
        for k, arrive, comp in zip(att["tick"].tolist(), att["arrive"], att["compute"], strict=True):
            row = rows.setdefault(int(k), {"tick": int(k)})
            row["attitude_arrive_us"], row["attitude_compute_us"] = float(arrive), float(comp)
    return [rows[k] for k in sorted(rows)]


# --------------------------------------------------------------------------------------------
# quadcascade log FILE


def summary(path: Path) -> list[str]:
    """The lines ``quadcascade log`` prints for ``path`` (a ``.tlog``, an ``.mcap`` or the view's ``.rrd``); a
    :class:`LogError` for an unknown extension or a missing or unreadable file."""
    kind = path.suffix.lower()
    if kind not in (".tlog", ".mcap", ".rrd"):
        raise LogError(f"{path}: unknown log kind {path.suffix or '(no extension)'!r}: expected a .tlog, an .mcap "
                       "or an .rrd")
    if not path.is_file():
        raise LogError(f"{path}: no such file")
    try:
        if kind == ".rrd":  # the live view's recording (quadcascade.view), read with Rerun's reader
            from quadcascade import view

            view.require()
            return view.rrd_summary(path)
        return tlog_summary(path) if kind == ".tlog" else mcap_summary(path)
    except LogError:
        raise
    except (OSError, ValueError, EOFError) as exc:
        raise LogError(f"{path}: cannot read it as {kind[1:]}: {exc}") from None


def tlog_stats(path: Path) -> dict[str, dict[str, float]]:
    """Per message type and sender (``"ATTITUDE 1/1"``) of a tlog, read with pymavlink's reader: count, first
    and last time (UNIX s, the log's stamps)."""
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(str(path), notimestamps=False, robust_parsing=True)
    out: dict[str, dict[str, float]] = {}
    try:
        while True:
            m = conn.recv_msg()
            if m is None:
                break
            name = m.get_type()
            if name != "BAD_DATA":
                name += f" {m.get_srcSystem()}/{m.get_srcComponent()}"
            t = float(getattr(m, "_timestamp", 0.0) or 0.0)
            s = out.setdefault(name, {"count": 0, "first": t, "last": t})
            s["count"] += 1
            s["last"] = t
    finally:
        conn.close()
    return out


def tlog_summary(path: Path) -> list[str]:
    stats = tlog_stats(path)
    bad = stats.pop("BAD_DATA", {}).get("count", 0)
    if not stats:
        raise LogError(f"{path}: no MAVLink messages in it (not a telemetry log?)")
    t0 = min(s["first"] for s in stats.values())
    t1 = max(s["last"] for s in stats.values())
    span = t1 - t0
    total = int(sum(s["count"] for s in stats.values()))
    types = len({name.split(" ", 1)[0] for name in stats})
    lines = [f"{path}: MAVLink telemetry log, {total} messages of {types} types over {span:.2f} s"
             + (f" ({int(bad)} bytes/frames not MAVLink skipped)" if bad else "")]
    lines.append(f"  {'message':<28} {'from':>7} {'count':>7} {'rate Hz':>8}")
    for name in sorted(stats):
        s = stats[name]
        d = s["last"] - s["first"]
        rate = f"{(s['count'] - 1) / d:8.2f}" if s["count"] > 1 and d > 0 else f"{'-':>8}"
        msg, who = name.split(" ", 1)
        lines.append(f"  {msg:<28} {who:>7} {int(s['count']):>7} {rate}")
    return lines


def mcap_stats(path: Path) -> dict[str, Any]:
    """Channels (topic -> schema, encoding, count) and the time span (ns) of an MCAP file (the ``mcap`` reader's
    summary; the messages counted if the file has none)."""
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    try:
        with path.open("rb") as f:
            reader = make_reader(f)
            s = reader.get_summary()
            if s is None or s.statistics is None:
                counts: dict[int, int] = {}
                t0 = t1 = None
                for _, channel, message in reader.iter_messages():
                    counts[channel.id] = counts.get(channel.id, 0) + 1
                    t0 = message.log_time if t0 is None else min(t0, message.log_time)
                    t1 = message.log_time if t1 is None else max(t1, message.log_time)
                s = reader.get_summary()
                chans, schemas = (s.channels, s.schemas) if s is not None else ({}, {})
                start, end = t0 or 0, t1 or 0
            else:
                counts, chans, schemas = dict(s.statistics.channel_message_counts), s.channels, s.schemas
                start, end = s.statistics.message_start_time, s.statistics.message_end_time
    except McapError as exc:
        raise ValueError(str(exc)) from None
    channels = {}
    for cid, c in chans.items():
        sc = schemas.get(c.schema_id)
        channels[c.topic] = {"schema": sc.name if sc else "", "schema_encoding": sc.encoding if sc else "",
                             "encoding": c.message_encoding, "count": int(counts.get(cid, 0))}
    return {"channels": dict(sorted(channels.items())), "start_ns": int(start), "end_ns": int(end)}


def mcap_summary(path: Path) -> list[str]:
    st = mcap_stats(path)
    chans = st["channels"]
    if not chans:
        raise LogError(f"{path}: no channels in it (not a flight log?)")
    span = (st["end_ns"] - st["start_ns"]) / 1e9
    total = sum(c["count"] for c in chans.values())
    lines = [f"{path}: MCAP, {total} messages on {len(chans)} channels, log time {st['start_ns'] / 1e9:.3f} .. "
             f"{st['end_ns'] / 1e9:.3f} s ({span:.3f} s)"]
    lines.append(f"  {'channel':<28} {'schema':<26} {'encoding':<10} {'count':>7}")
    for topic, c in chans.items():
        lines.append(f"  {topic:<28} {c['schema']:<26} {c['encoding']:<10} {c['count']:>7}")
    return lines

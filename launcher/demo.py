"""`python -m launcher demo` and `run`: the whole cell as supervised processes.

The demo starts a router with authentication and access control (random passwords written
under the output folder), every service of this checkout by its contract command, watches
the bus for a short scenario, then stops everything and writes a summary (JSON, Markdown, a
plot of the robot's speed scaling and the true human-robot distance, and camera snapshots).
"""

from __future__ import annotations

import contextlib
import json
import logging
import shutil
import signal
import sys
import time
from pathlib import Path

import numpy as np
import zenoh

from common import keys
from common.runtime import query_status
from common.session import open_session
from common.settings import ServiceSettings
from launcher.observer import CellObserver, PredictionHit
from launcher.supervisor import (
    ALL_SERVICES,
    Credentials,
    ProcessSpec,
    Supervisor,
    free_port,
    identity_env,
    implemented_services,
    port_in_use,
    router_argv,
    service_argv,
    warn_shared_variables,
)

log = logging.getLogger(__name__)
IDENTITIES = (*ALL_SERVICES, "launcher")
MISSING_STAGE_ISSUE = {"sensor_fusion": 3, "safety_fis": 4, "predictor": 5}
SENSOR_FUSION_START_S = 60.0
WARM_UP_S = 5.0  # after the first measured override


def start_cell(
    out_dir: Path,
    cell: str,
    seed: int,
    auth: bool,
    port: int | None = None,
    stop: StopRequest | None = None,
) -> tuple[Supervisor, str, Credentials | None]:
    """Start the router and every service; the simulator last, once sensor fusion is up (or
    not at all when `stop` is requested meanwhile). On an error, what was started is stopped."""
    endpoint = f"tcp/127.0.0.1:{port or free_port()}"
    credentials = Credentials(out_dir / "secrets", IDENTITIES).write() if auth else None
    supervisor = Supervisor(out_dir / "logs")
    dictionary = credentials.dictionary if credentials else None
    services = implemented_services()
    warn_shared_variables(services)
    try:
        supervisor.start(ProcessSpec("router", router_argv(endpoint, dictionary), {}))
        # The background sensor fusion captures from the first frames must be the empty
        # cell, before the simulated worker walks in.
        for service in sorted(services, key=lambda s: s == "workcell_sim"):
            if service == "workcell_sim" and "sensor_fusion" in services:
                _wait_for_sensor_fusion(endpoint, credentials, supervisor, stop)
                if stop:
                    break
            extra = {
                "workcell_sim": ["--seed", str(seed)],
                "sensor_fusion": ["--background-dir", str(out_dir / "background")],
            }.get(service, [])
            spec = ProcessSpec(service, service_argv(service, cell, endpoint, extra),
                               identity_env(credentials, service))  # fmt: skip
            supervisor.start(spec)
    except BaseException:
        supervisor.stop()
        raise
    return supervisor, endpoint, credentials


def _wait_for_sensor_fusion(
    endpoint: str, credentials, supervisor: Supervisor, stop: StopRequest | None
) -> None:
    session = observer_session(endpoint, credentials)
    try:
        up = wait_alive(session, ("sensor_fusion",), SENSOR_FUSION_START_S, supervisor, stop)
        if not up and not stop:
            log.warning("sensor fusion not up after %.0f s: starting the simulator anyway "
                        "(its background may show the worker)", SENSOR_FUSION_START_S)  # fmt: skip
    finally:
        session.close()


def observer_session(endpoint: str, credentials: Credentials | None, timeout_s: float = 20.0):
    settings = ServiceSettings(
        cell="observer",
        connect=[endpoint],
        mode="client",
        user="launcher" if credentials else None,
        password_file=credentials.password_file("launcher") if credentials else None,
    )
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return open_session(settings)
        except zenoh.ZError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


class StopRequest:
    """Ctrl-C or SIGTERM as a flag the launcher's loops check, within a `with` block.

    A KeyboardInterrupt raised while the main thread is inside a zenoh call can be lost
    there; the launcher then went on and restarted the services the same Ctrl-C had stopped.
    A handler that only sets a flag loses nothing."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.signal: int | None = None
        self._previous: dict[int, object] = {}

    def __enter__(self) -> StopRequest:
        for signum in self.SIGNALS:
            self._previous[signum] = signal.signal(signum, self._on_signal)
        return self

    def __exit__(self, *exc) -> None:
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)

    def _on_signal(self, signum: int, _frame) -> None:
        self.signal = signum

    def __bool__(self) -> bool:
        return self.signal is not None


def wait_alive(
    session: zenoh.Session,
    services: tuple[str, ...],
    timeout_s: float,
    supervisor: Supervisor | None = None,
    stop: StopRequest | None = None,
) -> set[str]:
    """The services that hold a liveliness token, once all do, after the timeout, or once
    `stop` is requested."""
    deadline = time.monotonic() + timeout_s
    alive: set[str] = set()
    while time.monotonic() < deadline and alive != set(services) and not stop:
        if supervisor is not None:
            supervisor.poll()
        for reply in session.liveliness().get(keys.alive_all(), timeout=1.0):
            if reply.ok is not None:
                _, service, _ = keys.parse_alive(str(reply.ok.key_expr))
                if service in services:
                    alive.add(service)
        time.sleep(0.2)
    return alive


class Progress:
    def __init__(self, total_s: float) -> None:
        self._total = total_s
        self._tty = sys.stderr.isatty()
        self._last_line = 0.0

    def show(self, elapsed: float, text: str) -> None:
        fraction = min(1.0, elapsed / self._total)
        bar = "#" * int(30 * fraction) + "-" * (30 - int(30 * fraction))
        line = f"[{bar}] {elapsed:5.1f}/{self._total:.0f} s  {text}"
        if self._tty:
            sys.stderr.write("\r" + line[:120].ljust(120))
            sys.stderr.flush()
        elif elapsed - self._last_line >= 5.0:
            sys.stderr.write(line + "\n")
            self._last_line = elapsed

    def done(self) -> None:
        if self._tty:
            sys.stderr.write("\n")


def run_demo(duration_s: float, out_dir: Path, cell: str, seed: int, auth: bool) -> int:
    out_dir.mkdir(parents=True, exist_ok=True)
    # Every demo captures its background afresh (a model left by another run or version
    # could show a person).
    shutil.rmtree(out_dir / "background", ignore_errors=True)
    services = implemented_services()
    interrupted = False
    statuses = []
    alive: set[str] = set()
    observer = None
    supervisor = None
    try:
        with StopRequest() as stop:
            supervisor, endpoint, credentials = start_cell(out_dir, cell, seed, auth, stop=stop)
            session = observer_session(endpoint, credentials)
            observer = CellObserver(session, cell)
            alive = wait_alive(session, services, 60.0, supervisor, stop)
            if alive != set(services) and not stop:
                log.error("not alive after 60 s: %s", sorted(set(services) - alive))
            progress = Progress(duration_s)
            start = time.monotonic()
            while (elapsed := time.monotonic() - start) < duration_s and not stop:
                supervisor.poll()
                progress.show(elapsed, _progress_text(observer))
                time.sleep(0.25)
            progress.done()
            interrupted = bool(stop)
            if interrupted:
                log.warning("interrupted: stopping every process")
            else:
                statuses = query_status(session, cell)
    except KeyboardInterrupt:  # before the handlers were in place
        interrupted = True
        log.warning("interrupted: stopping every process")
    except zenoh.ZError as exc:
        interrupted = True
        log.error("cannot reach the router (%s): see %s", exc, out_dir / "logs" / "router.log")
    finally:
        codes = supervisor.stop() if supervisor is not None else {}
    summary = build_summary(observer, statuses, codes, alive, services, duration_s, interrupted)
    summary["restarts"] = supervisor.restarts if supervisor is not None else {}
    write_outputs(out_dir, summary, observer)
    sys.stdout.write(render_markdown(summary))
    with contextlib.suppress(Exception):
        if observer is not None:
            observer.close()
            session.close()
    return 0 if all(c == 0 for c in codes.values()) and not interrupted else 1


def run_cell(out_dir: Path, cell: str, seed: int, auth: bool, port: int = 7447) -> int:
    busy = port_in_use(port)
    if busy is not None:
        log.error("the router cannot listen on 127.0.0.1:%d (%s): another cell running? "
                  "choose another --port", port, busy.strerror or busy)  # fmt: skip
        return 1
    with StopRequest() as stop:
        try:
            supervisor, endpoint, _ = start_cell(out_dir, cell, seed, auth, port=port, stop=stop)
        except zenoh.ZError as exc:
            log.error("cannot reach the router (%s): see %s", exc, out_dir / "logs" / "router.log")
            return 1
        log.info("cell %s running on %s; Ctrl-C stops it", cell, endpoint)
        while not stop:
            supervisor.poll()
            time.sleep(0.5)
    codes = supervisor.stop()
    return 0 if all(c == 0 for c in codes.values()) else 1


def _progress_text(observer: CellObserver) -> str:
    frames = sum(s.count for k, s in observer.streams.items() if k.endswith("/depth"))
    k = observer.k_series[-1][1] if observer.k_series else float("nan")
    return f"depth frames {frames}  robot k {k:.2f}"


def build_summary(observer, statuses, codes, alive, services, duration_s, interrupted) -> dict:
    missing = [s for s in ALL_SERVICES if s not in services]
    summary: dict = {
        "duration_s": duration_s,
        "interrupted": interrupted,
        "services_running": sorted(alive),
        "stages_not_built_yet": {s: f"issue {MISSING_STAGE_ISSUE.get(s, '?')}" for s in missing},
        "exit_codes": codes,
        "published": {},
        "received_by_observer": {},
    }
    for status in statuses:
        published = {k[10:]: v for k, v in status.counters.items() if k.startswith("published.")}
        summary["published"][f"{status.service}/{status.instance}"] = published
    if observer is None:
        return summary
    summary["received_by_observer"] = {k: s.summary() for k, s in sorted(observer.streams.items())}
    series = observer.k_series
    summary["robot"] = {"cycles": series[-1][2] if series else 0,
                        **_speed_figures(series), "k_over_time": _per_second(series)}  # fmt: skip
    summary.update(_latency_figures(observer))
    summary.update(_truth_figures(observer))
    summary["predictor"] = _predictor_summary(observer, statuses)
    return summary


def _latency_figures(observer: CellObserver) -> dict:
    """Capture-to-applied latency, over the whole demo and after its warm-up (as the latency
    benchmark leaves out: the FIS's start hold and the first frames are start-up, not the
    cell's steady state), with the robot's speed figures over the same stretch."""
    latency = observer.override_latency
    if not latency:
        return {"capture_to_override_applied_ms":
                "no override was applied: the safety FIS is not running",
                "after_warm_up": None}  # fmt: skip
    steady_s = latency[0][0] + WARM_UP_S
    steady_latency = [ms for t, ms in latency if t >= steady_s]
    after_warm_up = {
        "from_s": round(steady_s, 1),
        **_speed_figures([row for row in observer.k_series if row[0] >= steady_s]),
        "capture_to_override_applied_ms": _percentiles(steady_latency) if steady_latency else None,
    }
    return {"capture_to_override_applied_ms": _percentiles([ms for _, ms in latency]),
            "after_warm_up": after_warm_up}  # fmt: skip


def _speed_figures(series: list[tuple[float, float, int, str]]) -> dict:
    ks = np.array([k for _, k, _, _ in series])
    if not ks.size:
        return {"k_mean": None, "time_stopped_fraction": None}
    return {"k_mean": round(float(ks.mean()), 3),
            "time_stopped_fraction": round(float((ks == 0).mean()), 3)}  # fmt: skip


def _percentiles(latency_ms: list[float]) -> dict:
    return {"p50": round(float(np.percentile(latency_ms, 50)), 3),
            "p99": round(float(np.percentile(latency_ms, 99)), 3),
            "overrides": len(latency_ms)}  # fmt: skip


def _truth_figures(observer: CellObserver) -> dict:
    figures: dict = {"perceived_distance_error_m": None}
    errors = np.abs(np.array(observer.distance_errors_m))
    if errors.size:
        figures["perceived_distance_error_m"] = {
            "median": round(float(np.median(errors)), 3),
            "p95": round(float(np.percentile(errors, 95)), 3),
            "pairs": int(errors.size),
        }
    distances = [d for _, d, _ in observer.truth_series if d is not None]
    figures["true_min_distance_m"] = round(min(distances), 3) if distances else None
    moving = observer.true_distances_moving_m
    figures["true_min_distance_moving_m"] = round(min(moving), 3) if moving else None
    figures["reaches_seen"] = sorted({r for _, _, r in observer.truth_series if r >= 0})
    return figures


def _predictor_summary(observer: CellObserver, statuses) -> dict:
    notes = [n for s in statuses if s.service == "predictor" for n in s.notes]
    hits = observer.prediction_hits
    halfway = _right_halfway(hits)
    return {
        "predictions": stream.count if (stream := observer.streams.get("prediction/region")) else 0,
        "frames_during_reaches": len(hits),
        "right_during_reaches": round(float(np.mean([h.right for h in hits])), 3) if hits else None,
        "reaches_halfway": len(halfway),
        "reaches_right_halfway": sum(halfway),
        "notes": notes,
    }


def _right_halfway(hits: list[PredictionHit]) -> list[bool]:
    """Per reach, whether the prediction was right at its first frame half-way through (by
    time): a reach's first frames cannot tell yet, so the per-frame figure reads low. The
    offline counterpart is `box_reaches_from_half_time` (`predictor score`); `evaluate`'s
    50 % by distance is later in the reach."""
    first: dict[int, PredictionHit] = {}
    for hit in hits:
        if hit.reach_start_ns is None or hit.progress is None or hit.progress < 0.5:
            continue
        known = first.get(hit.reach_start_ns)
        if known is None or hit.progress < known.progress:
            first[hit.reach_start_ns] = hit
    return [hit.right for hit in first.values()]


def _per_second(series: list[tuple[float, float, int, str]]) -> list[list[float]]:
    out: list[list[float]] = []
    next_t = 0.0
    for t, k, _, _ in series:
        if t >= next_t:
            out.append([round(t, 1), round(k, 3)])
            next_t = t + 1.0
    return out


def render_markdown(summary: dict) -> str:
    lines = ["", "# Demo summary", ""]
    lines.append(f"Services running: {', '.join(summary['services_running']) or 'none'}")
    for stage, issue in summary["stages_not_built_yet"].items():
        lines.append(f"Not built yet: {stage} ({issue})")
    robot = summary.get("robot", {})
    if robot:
        lines.append(
            f"Robot: {robot['cycles']} cycles, mean k {robot['k_mean']}, stopped "
            f"{_percent(robot['time_stopped_fraction'])} of the time"
        )
        if "safety_fis" in summary["stages_not_built_yet"]:
            lines.append("  (held still by its watchdog: no safety FIS, no override, no motion)")
    latency = summary.get("capture_to_override_applied_ms")
    if isinstance(latency, dict):
        latency = _latency_text(latency)
    lines.append(f"Capture-to-override-applied latency (measured overrides): {latency}")
    steady = summary.get("after_warm_up")
    if steady:
        lines.append(
            f"From {steady['from_s']:.1f} s (5 s after the first measured override): mean k "
            f"{steady['k_mean']}, stopped {_percent(steady['time_stopped_fraction'])}, "
            f"latency {_latency_text(steady['capture_to_override_applied_ms'])}"
        )
    lines += [
        "",
        "| stream | received | rate Hz | latency p50 ms | p99 ms |",
        "|---|---|---|---|---|",
    ]
    for stream, stats in summary.get("received_by_observer", {}).items():
        lines.append(
            f"| {stream} | {stats['received']} | {stats['rate_hz']} | "
            f"{stats['latency_ms_p50']} | {stats['latency_ms_p99']} |"
        )
    lines.append("")
    for instance, published in summary.get("published", {}).items():
        counts = ", ".join(f"{k} {v}" for k, v in sorted(published.items()))
        lines.append(f"Published by {instance}: {counts}")
    if robot.get("k_over_time"):
        series = " ".join(f"{t:.1f}s:{k:.2f}" for t, k in robot["k_over_time"])
        lines.append(f"Applied k over time (s from launch): {series}")
    lines.append(
        f"True minimum human-robot distance: {summary.get('true_min_distance_moving_m')} m "
        f"while the robot moved, {summary.get('true_min_distance_m')} m at any time"
    )
    if summary.get("perceived_distance_error_m"):
        e = summary["perceived_distance_error_m"]
        lines.append(f"Perceived vs true distance: |error| median {e['median']} m, "
                     f"p95 {e['p95']} m over {e['pairs']} frame sets")  # fmt: skip
    lines.append(f"Regions reached into: {summary.get('reaches_seen')}")
    predictor = summary.get("predictor")
    if predictor:
        lines.append(
            f"Region predictions: {predictor['predictions']}; during true reaches "
            f"{predictor['frames_during_reaches']} frames, "
            f"right {predictor['right_during_reaches']}; half-way through a reach, right in "
            f"{predictor['reaches_right_halfway']} of {predictor['reaches_halfway']} reaches"
        )
        lines += [f"  predictor: {note}" for note in predictor["notes"]]
    lines.append(f"Exit codes: {summary['exit_codes']}")
    return "\n".join(lines) + "\n"


def _percent(fraction: float | None) -> str:
    return "n/a" if fraction is None else f"{100 * fraction:.0f} %"


def _latency_text(latency: dict | None) -> str:
    if latency is None:
        return "none measured"
    return (f"p50 {latency['p50']:.1f} ms, p99 {latency['p99']:.1f} ms "
            f"({latency['overrides']} overrides)")  # fmt: skip


def write_outputs(out_dir: Path, summary: dict, observer: CellObserver | None) -> None:
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
    (out_dir / "summary.md").write_text(render_markdown(summary))
    if observer is None:
        return
    _plot(out_dir / "timeline.png", observer)
    _snapshots(out_dir, observer)
    log.info("summary written to %s", out_dir)


def _plot(path: Path, observer: CellObserver) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_k, ax_d) = plt.subplots(2, 1, sharex=True, figsize=(9, 5))
    if observer.k_series:
        t, k = zip(*[(t, k) for t, k, _, _ in observer.k_series], strict=True)
        ax_k.plot(t, k, lw=1)
    ax_k.set_ylabel("applied k")
    ax_k.set_ylim(-0.05, 1.05)
    truth = [(t, d, r) for t, d, r in observer.truth_series if d is not None]
    if truth:
        t, d, r = zip(*truth, strict=True)
        ax_d.plot(t, d, lw=1, label="true min distance")
        reaching = np.array(r) >= 0
        ax_d.fill_between(t, 0, max(d), where=reaching, alpha=0.2, label="reaching a box")
        ax_d.legend(loc="upper right")
    ax_d.set_ylabel("human-robot distance (m)")
    ax_d.set_xlabel("time (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _snapshots(out_dir: Path, observer: CellObserver) -> None:
    import cv2

    for camera, frame in observer.latest_depth.items():
        depth = frame.depth_mm.astype(np.float32)
        scaled = np.clip(255 * (depth - 300) / 4500, 0, 255).astype(np.uint8)
        image = cv2.applyColorMap(255 - scaled, cv2.COLORMAP_JET)
        image[frame.depth_mm == 0] = 0
        cv2.imwrite(str(out_dir / f"{camera}_depth.png"), image)
    for camera, frame in observer.latest_thermal.items():
        scaled = np.clip(255 * (frame.temperature_c - 18) / 30, 0, 255).astype(np.uint8)
        cv2.imwrite(
            str(out_dir / f"{camera}_thermal.png"), cv2.applyColorMap(scaled, cv2.COLORMAP_INFERNO)
        )

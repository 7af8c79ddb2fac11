"""The service runtime: session, streams, liveliness, status, counters and shutdown.

A service builds one `ServiceRuntime`, declares its streams through it in `__init__`, and
does its work in small callbacks run by `spin` (periodic) or by its own loop. The runtime
keeps three promises for every service:

- no exception escapes a zenoh callback: decoding errors are counted and logged (rate
  limited), anything else is logged with its traceback and counted;
- nothing blocks inside a zenoh callback: latest-value streams keep only the newest sample
  (an overwritten one counts as dropped), command streams go into a bounded queue;
- SIGTERM and SIGINT end `spin` cleanly, the liveliness token goes away with the session.
"""

from __future__ import annotations

import contextlib
import faulthandler
import logging
import queue
import signal
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from typing import Generic, Protocol, Self, TypeVar

import numpy as np
import zenoh
from threadpoolctl import threadpool_limits

from common import keys
from common.codec import CodecError, decode, encode
from common.messages import Message, ServiceStatus
from common.session import SessionStopped, open_session
from common.settings import ServiceSettings, config_digest
from common.signals import ignore_signals_while_exiting

log = logging.getLogger(__name__)
M = TypeVar("M", bound=Message)


class Counters:
    """Named event counts of one service, safe to bump from zenoh's threads."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._counts: dict[str, int] = {}

    def add(self, name: str, n: int = 1) -> None:
        with self._lock:
            self._counts[name] = self._counts.get(name, 0) + n

    def get(self, name: str) -> int:
        with self._lock:
            return self._counts.get(name, 0)

    def snapshot(self) -> dict[str, int]:
        with self._lock:
            return dict(self._counts)


class ThrottledLog:
    """Logs a recurring problem at most once per interval, with how often it happened."""

    def __init__(self, logger: logging.Logger, interval_s: float = 5.0) -> None:
        self._logger = logger
        self._interval = interval_s
        self._last: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}
        self._lock = threading.Lock()

    def warning(self, topic: str, message: str, *args: object, exc_info: bool = False) -> None:
        now = time.monotonic()
        with self._lock:
            if now - self._last.get(topic, -1e9) < self._interval:
                self._suppressed[topic] = self._suppressed.get(topic, 0) + 1
                return
            self._last[topic] = now
            skipped = self._suppressed.pop(topic, 0)
        suffix = f" ({skipped} more since last report)" if skipped else ""
        self._logger.warning(message + suffix, *args, exc_info=exc_info)


class LatestValue(Generic[M]):
    """The newest sample of a stream; older unread samples are dropped and counted.

    With `by_capture_s`, newest means newest capture for that long: a sample whose
    `source_stamp_ns` is older than the one held (late, e.g. from a slower replica) is dropped
    and counted as `out_of_order.<name>` while the held one arrived less than `by_capture_s`
    ago, so that a decision never goes back to an older measurement. After that the stream
    is taken as it comes again: a sample stamped ahead of its clock (a replica's clock out
    of step, a restarted lockstep simulator) cannot shut out the correct ones for longer.
    """

    def __init__(self, name: str, counters: Counters, by_capture_s: float | None = None) -> None:
        self.name = name
        self._counters = counters
        self._by_capture_s = by_capture_s
        self._lock = threading.Lock()
        self._value: M | None = None
        self._fresh = False
        self._received_at = 0.0
        self.arrived = threading.Event()

    def put(self, value: M) -> bool:
        """Hold `value` as the newest sample; False when it is dropped as out of order."""
        with self._lock:
            if self._out_of_order(value):
                self._counters.add(f"out_of_order.{self.name}")
                return False
            if self._fresh:
                self._counters.add(f"dropped.{self.name}")
            self._value, self._fresh = value, True
            self._received_at = time.monotonic()
        self.arrived.set()
        return True

    def _out_of_order(self, value: M) -> bool:
        held = self._value
        return (
            self._by_capture_s is not None
            and held is not None
            and value.source_stamp_ns < held.source_stamp_ns
            and time.monotonic() - self._received_at < self._by_capture_s
        )

    def take(self) -> M | None:
        """The newest sample not taken yet, or None."""
        with self._lock:
            if not self._fresh:
                return None
            self._fresh = False
            self.arrived.clear()
            return self._value

    def peek(self) -> M | None:
        """The newest sample, taken or not."""
        with self._lock:
            return self._value

    def age_s(self) -> float:
        """Seconds since the newest sample arrived (infinite before the first)."""
        with self._lock:
            return time.monotonic() - self._received_at if self._value is not None else np.inf


class CommandQueue(Generic[M]):
    """Commands in arrival order; when full, new ones are dropped and counted."""

    def __init__(self, name: str, counters: Counters, maxsize: int) -> None:
        self.name = name
        self._counters = counters
        self._queue: queue.Queue[M] = queue.Queue(maxsize)

    def put(self, value: M) -> None:
        try:
            self._queue.put_nowait(value)
        except queue.Full:
            self._counters.add(f"dropped.{self.name}")

    def get(self, timeout: float | None = None) -> M | None:
        try:
            return self._queue.get(timeout=timeout) if timeout else self._queue.get_nowait()
        except queue.Empty:
            return None

    def drain(self) -> list[M]:
        items = []
        while (item := self.get()) is not None:
            items.append(item)
        return items


class MessagePublisher:
    """Encodes and publishes messages on one key, numbering them."""

    def __init__(self, publisher: zenoh.Publisher, name: str, counters: Counters) -> None:
        self._publisher = publisher
        self._name = name
        self._counters = counters
        self._seq = 0
        self.closed = False

    @property
    def blocks(self) -> bool:
        """Whether a put waits on congestion (rather than dropping the sample)."""
        return self._publisher.congestion_control == zenoh.CongestionControl.BLOCK

    def next_seq(self) -> int:
        self._seq += 1
        return self._seq

    def put(self, message: Message) -> None:
        if self.closed:
            return
        try:
            self._publisher.put(encode(message))
        except zenoh.ZError:
            # Shutdown undeclares publishers while a work loop may still finish its step.
            if not self.closed:
                raise
            return
        self._counters.add(f"published.{self._name}")

    def undeclare(self) -> None:
        self.closed = True
        self._publisher.undeclare()


class ServiceRuntime:
    """Owns (or borrows) a zenoh session and everything one service declares on it."""

    def __init__(
        self,
        service: str,
        settings: ServiceSettings,
        session: zenoh.Session | None = None,
        *,
        handle_signals: bool = False,
    ) -> None:
        self.service = service
        self.settings = settings
        self.cell = settings.cell
        self.counters = Counters()
        self.stop_event = threading.Event()
        self._signalled = False
        self._throttled = ThrottledLog(logging.getLogger(f"services.{service}"))
        self._started = time.monotonic()
        self._processing_s: deque[float] = deque(maxlen=2048)
        if handle_signals:
            self.install_signal_handlers()
        self._owns_session = session is None
        self.session = open_session(settings, self.stop_event) if session is None else session
        self._declared: list[object] = []
        self._status_hooks: list[Callable[[], dict[str, float | int | str | None]]] = []
        self._notes: Callable[[], tuple[str, ...]] = tuple
        self.state = "starting"
        self._token: zenoh.LivelinessToken | None = None
        self._status_key = keys.status(self.cell, service, settings.instance)
        self._declared.append(
            self.session.declare_queryable(self._status_key, self._guard(self._on_status))
        )
        log.info("%s/%s up on cell %s", service, settings.instance, self.cell)

    def announce(self) -> None:
        """Declare the liveliness token: the node is wired, its subscriptions are declared.

        Not at construction: a node may take seconds to build (models, compiled kernels), and
        whoever waits for the token (a simulator in lockstep, a health check) must then find
        it listening, not ticks lost to subscriptions not declared yet.
        """
        if self._token is None:
            self._token = self.session.liveliness().declare_token(
                keys.alive(self.cell, self.service, self.settings.instance)
            )
            self.state = "running"

    # -- streams -----------------------------------------------------------------------------

    def publisher(
        self, key: str, name: str, *, express: bool = False, block: bool = False
    ) -> MessagePublisher:
        """A publisher for a latest-value stream: on congestion, drop rather than block.

        `block`: wait instead, for a stream whose every sample is awaited (a lockstep
        simulator's frames: one dropped would hold the loop until its timeout).
        """
        congestion = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
        publisher = self.session.declare_publisher(
            key, congestion_control=congestion, express=express
        )
        wrapper = MessagePublisher(publisher, name, self.counters)
        self._declared.append(wrapper)
        return wrapper

    def latest(
        self,
        key: str,
        model: type[M],
        name: str,
        on_message: Callable[[M], None] | None = None,
        by_capture_s: float | None = None,
    ) -> LatestValue[M]:
        """Subscribe to a stream keeping only its newest sample (by capture stamp with
        `by_capture_s`: see `LatestValue`).

        `on_message`, when given, runs in zenoh's thread after the sample is stored: it must
        be short and must not block (e.g. set an event, or note a stamp).
        """
        target: LatestValue[M] = LatestValue(name, self.counters, by_capture_s)

        def deliver(message: M) -> None:
            if target.put(message) and on_message is not None:
                on_message(message)

        self._subscribe(key, model, name, deliver)
        return target

    def subscribe(self, key: str, model: type[M], name: str, on_message: Callable[[M], None]):
        """Subscribe with a callback of the service's own (decoded, counted, guarded).

        The callback runs in zenoh's thread: it must only store the message (e.g. per camera)
        or set an event, never block.
        """
        self._subscribe(key, model, name, on_message)

    def queue(self, key: str, model: type[M], name: str, maxsize: int = 256) -> CommandQueue[M]:
        """Subscribe to a command stream: every sample is kept, in order, up to maxsize."""
        target: CommandQueue[M] = CommandQueue(name, self.counters, maxsize)
        self._subscribe(key, model, name, target.put)
        return target

    def _subscribe(self, key: str, model: type[M], name: str, deliver: Callable[[M], None]) -> None:
        def on_sample(sample: zenoh.Sample) -> None:
            try:
                message = decode(model, sample.payload.to_bytes())
            except CodecError as exc:
                self.counters.add(f"decode_errors.{name}")
                self._throttled.warning(
                    f"decode.{name}",
                    "dropped a bad %s sample on %s: %s",
                    name,
                    sample.key_expr,
                    exc,
                )
                return
            if message.cell != self.cell:
                self.counters.add(f"decode_errors.{name}")
                self._throttled.warning(
                    f"cell.{name}",
                    "dropped a %s of cell %r on cell %r",
                    name,
                    message.cell,
                    self.cell,
                )
                return
            self.counters.add(f"received.{name}")
            deliver(message)

        self._declared.append(self.session.declare_subscriber(key, self._guard(on_sample)))

    def queryable(self, key: str, handler: Callable[[zenoh.Query], None]) -> None:
        self._declared.append(self.session.declare_queryable(key, self._guard(handler)))

    def _guard(self, callback: Callable[..., None]) -> Callable[..., None]:
        """Wrap a zenoh callback so that nothing escapes it."""

        def guarded(*args: object) -> None:
            try:
                callback(*args)
            except Exception:
                self.counters.add("callback_errors")
                self._throttled.warning(
                    f"callback.{getattr(callback, '__name__', '')}",
                    "%s: error in a zenoh callback", self.service, exc_info=True,
                )  # fmt: skip

        return guarded

    # -- status -------------------------------------------------------------------------------

    def add_status(self, hook: Callable[[], dict[str, float | int | str | None]]) -> None:
        """Extra figures for the status reply (e.g. latencies, model state)."""
        self._status_hooks.append(hook)

    def set_notes(self, notes: Callable[[], tuple[str, ...]]) -> None:
        self._notes = notes

    @contextlib.contextmanager
    def processing(self) -> Iterator[None]:
        """Time one unit of work for the processing p50/p99 of the status."""
        start = time.perf_counter()
        try:
            yield
        finally:
            self._processing_s.append(time.perf_counter() - start)

    def status(self) -> ServiceStatus:
        durations = np.array(self._processing_s, dtype=float) * 1e3
        p50, p99 = np.percentile(durations, [50, 99]) if durations.size else (None, None)
        details: dict[str, float | int | str | None] = {}
        for hook in self._status_hooks:
            details.update(hook())
        now = time.time_ns()
        return ServiceStatus(
            cell=self.cell,
            seq=0,
            stamp_ns=now,
            source_stamp_ns=now,
            service=self.service,
            instance=self.settings.instance,
            state=self.state,
            uptime_s=time.monotonic() - self._started,
            counters=self.counters.snapshot(),
            processing_ms_p50=None if p50 is None else float(p50),
            processing_ms_p99=None if p99 is None else float(p99),
            config_digest=config_digest(self.settings),
            notes=self._notes(),
            details=details,
        )

    def _on_status(self, query: zenoh.Query) -> None:
        # Reply on this instance's own key, not the query's (maybe wildcard) one: each
        # instance's reply is then distinct, and the router's access control can allow it.
        query.reply(self._status_key, encode(self.status()))

    # -- lifecycle ----------------------------------------------------------------------------

    def install_signal_handlers(self) -> None:
        """SIGTERM/SIGINT set the stop event (main thread only)."""

        def stop(signum: int, _frame: object) -> None:
            # A second signal can run this handler again inside the first one; Event.set takes
            # a lock, so only the first may get that far (or the two deadlock).
            if self._signalled:
                return
            self._signalled = True
            log.info("%s: %s received, stopping", self.service, signal.Signals(signum).name)
            self.stop_event.set()

        signal.signal(signal.SIGTERM, stop)
        signal.signal(signal.SIGINT, stop)

    def spin(self, period_s: float, callback: Callable[[], None]) -> None:
        """Call `callback` every period until stopped; an error is logged and counted."""
        deadline = time.monotonic()
        while not self.stop_event.is_set():
            try:
                callback()
            except Exception:
                self.counters.add("step_errors")
                self._throttled.warning(
                    "step", "%s: error in the periodic step", self.service, exc_info=True
                )
            deadline += period_s
            delay = deadline - time.monotonic()
            if delay < -period_s:
                self.counters.add("overruns")
                deadline = time.monotonic()
            elif delay > 0:
                self.stop_event.wait(delay)

    def close(self) -> None:
        self.stop_event.set()
        self.state = "stopped"
        for entity in reversed(self._declared):
            with contextlib.suppress(Exception):
                entity.undeclare()  # type: ignore[attr-defined]
        if self._token is not None:
            with contextlib.suppress(Exception):
                self._token.undeclare()
        if self._owns_session:
            self.session.close()
        log.info("%s/%s stopped", self.service, self.settings.instance)

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Node(Protocol):
    """A service's node: wired to the bus in `__init__`, working in `run` until stopped."""

    def run(self) -> None: ...


S = TypeVar("S", bound=ServiceSettings)


def run_service(service: str, settings: S, build: Callable[[ServiceRuntime, S], Node]) -> int:
    """The lifecycle of a service process: logs, runtime, node, run until SIGTERM/SIGINT.
    SIGUSR1 writes every thread's stack to stderr (a process that seems wedged says where)."""
    configure_logging(settings.log_level)
    faulthandler.register(signal.SIGUSR1, all_threads=True)
    try:
        with (
            threadpool_limits(limits=settings.compute_threads),
            ServiceRuntime(service, settings, handle_signals=True) as runtime,
        ):
            node = build(runtime, settings)
            runtime.announce()
            node.run()
    except SessionStopped:
        log.info("%s stopped before it could connect", service)
    ignore_signals_while_exiting()
    return 0


def configure_logging(level: str) -> None:
    logging.basicConfig(
        level=level,
        format="%(asctime)s %(levelname)-7s %(name)s: %(message)s",
    )


def query_status(session: zenoh.Session, cell: str, timeout_s: float = 2.0) -> list[ServiceStatus]:
    """Status of every instance of a cell (used by the launcher and the tests)."""
    replies = []
    replies_iter = session.get(
        keys.all_status(cell),
        target=zenoh.QueryTarget.ALL,
        consolidation=zenoh.ConsolidationMode.NONE,
        timeout=timeout_s,
    )
    for reply in replies_iter:
        if reply.ok is None:
            continue
        with contextlib.suppress(CodecError):
            status = decode(ServiceStatus, reply.ok.payload.to_bytes())
            key = str(reply.ok.key_expr)
            # Access control lets a service reply only on its own keys, but a service's
            # output subtree (`hrc/*/robot/**`) holds keys shaped like a status key, and a
            # payload may name any service: the key must be that service's status key.
            if status.service in keys.SERVICES and key == keys.status(
                cell, status.service, status.instance
            ):
                replies.append(status)
            else:
                log.warning("a status reply on %s claims to be %s/%s: ignored", key,
                            status.service, status.instance)  # fmt: skip
    return replies

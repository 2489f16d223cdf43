"""What the nodes share: QoS profiles, typed parameter declaration, the background worker that
runs the core and streams its output (with the start-up handshake of shared/ros2-without-apt.md),
and :func:`run_node` behind every ``main()``. All computation lives below, in the core layers."""
from __future__ import annotations

import faulthandler
import gc
import os
import queue
import signal
import sys
import threading
import time
from typing import Callable

import rclpy
import rclpy.logging
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from delta_twin.ros.env import confine_dds_to_loopback

# /delta/joint_reference: the last command stays available to late subscribers ("latched")
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
# per-tick streams, publisher side: reliable, with a history deep enough to hold a whole run
# (100 s at 1 kHz), so that whatever a slow subscriber missed in a burst can still be resent.
# Measured across processes: 40000/40000 delivered with this depth, about 7000/20000 with
# depth 1000 (the writer overwrote unacknowledged samples). History memory is allocated as
# used and reused once acknowledged; the depth itself costs nothing.
STREAM_DEPTH = 100_000
STREAM_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=STREAM_DEPTH,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
# subscriber side of the streams: keep everything until taken, so no sample is dropped
SUBSCRIBE_QOS = QoSProfile(history=HistoryPolicy.KEEP_ALL,
                           reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.VOLATILE)
# /clock: a stream like the others (a best-effort subscriber, as rclpy's time source, matches it)
CLOCK_QOS = STREAM_QOS

_PTYPES = {
    bool: Parameter.Type.BOOL, int: Parameter.Type.INTEGER, float: Parameter.Type.DOUBLE,
    str: Parameter.Type.STRING,
}


def declare(node, name: str, default, description: str, *, array_of: type | None = None,
            minimum: float | None = None, maximum: float | None = None,
            constraints: str = "", read_only: bool = True):
    """Declare one typed parameter with a descriptor and return its value.

    Arrays give ``array_of`` (str, float, ...); an empty default array is declared typed but
    unset (rclpy cannot type an empty list) and read back as []. ``minimum``/``maximum`` become
    the descriptor's range. Read-only by default: the nodes read their parameters once.
    """
    if array_of is not None:
        ptype = {str: Parameter.Type.STRING_ARRAY, float: Parameter.Type.DOUBLE_ARRAY,
                 int: Parameter.Type.INTEGER_ARRAY, bool: Parameter.Type.BOOL_ARRAY}[array_of]
    else:
        ptype = _PTYPES[type(default)]
    descriptor = ParameterDescriptor(name=name, type=ptype.value, description=description,
                                     additional_constraints=constraints, read_only=read_only)
    if minimum is not None or maximum is not None:
        if ptype == Parameter.Type.INTEGER:
            descriptor.integer_range = [IntegerRange(
                from_value=int(minimum if minimum is not None else -2**63),
                to_value=int(maximum if maximum is not None else 2**63 - 1), step=0)]
        elif ptype == Parameter.Type.DOUBLE:
            descriptor.floating_point_range = [FloatingPointRange(
                from_value=float(minimum if minimum is not None else -1.7e308),
                to_value=float(maximum if maximum is not None else 1.7e308), step=0.0)]
    if array_of is not None and len(default) == 0:
        node.declare_parameter(name, ptype, descriptor)
        param = node.get_parameter_or(name, Parameter(name, ptype, []))
        value = param.value
        return [] if value is None else list(value)
    value = node.declare_parameter(name, default, descriptor).value
    return list(value) if array_of is not None else value


class Worker:
    """One background thread running jobs in order; a job submitted while busy waits (latest wins).

    Jobs get the stop event and must return soon after it is set; :meth:`stop` sets it and
    joins the thread (call it from the node's ``destroy_node``, before ``rclpy.shutdown``).
    """

    def __init__(self, name: str, run: Callable[[object, threading.Event], None], logger):
        self._run = run
        self._logger = logger
        self.stop_event = threading.Event()
        self._cond = threading.Condition()
        self._pending = None
        self._has_pending = False
        self.busy = False
        self.jobs_done = 0
        self._thread = threading.Thread(target=self._loop, name=name, daemon=True)
        self._thread.start()

    def submit(self, job) -> bool:
        """Queue a job; returns False if it replaced one still waiting."""
        with self._cond:
            replaced = self._has_pending
            self._pending, self._has_pending = job, True
            self._cond.notify()
        return not replaced

    def idle(self) -> bool:
        with self._cond:
            return not self.busy and not self._has_pending

    def _loop(self) -> None:
        while True:
            with self._cond:
                while not self._has_pending and not self.stop_event.is_set():
                    self._cond.wait(0.5)
                if self.stop_event.is_set():
                    return
                job, self._pending, self._has_pending = self._pending, None, False
                self.busy = True
            try:
                self._run(job, self.stop_event)
            except Exception as exc:  # noqa: BLE001 - a failed job is logged, the node lives on
                self._logger.error(f"{type(exc).__name__}: {exc}")
            finally:
                with self._cond:
                    self.busy = False
                    self.jobs_done += 1

    def stop(self, timeout: float = 10.0) -> None:
        self.stop_event.set()
        with self._cond:
            self._cond.notify_all()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout)


#: CHOSEN: how long a publisher's other streams may take to match the subscribers the graph already
#: knows of, once its first stream has its readers [s]: discovery on loopback matches them within
#: milliseconds of each other; 2 s is generous and bounds the wait on a reader that never matches
OTHER_READERS_WAIT_S = 2.0


def wait_for_readers(publisher, count: int, timeout_s: float, settle_s: float,
                     stop: threading.Event, logger, topic: str, others=(), node=None) -> bool:
    """Block until ``publisher`` has ``count`` matched subscriptions, then until each of the
    ``others`` (the node's other stream publishers) is matched with every subscriber of its topic
    that ``node`` knows of, then ``settle_s`` more.

    A volatile sample published before its reader matched is lost to it: a monitor matched on
    /joint_states but not yet on /delta/ee_position would get the first joint states and not the
    first tool points (a CI run's deviation rows went out with NaN there). A just-matched
    subscriber can still miss the first messages (shared/ros2-without-apt.md, "Start-up race");
    the settle delay cures that. Returns False if stopped; on timeout it logs a warning and
    returns True (publishing goes ahead).
    """
    if count <= 0:
        return not stop.is_set()
    deadline = time.monotonic() + timeout_s
    while publisher.get_subscription_count() < count:
        if stop.wait(0.01):
            return False
        if time.monotonic() > deadline:
            logger.warning(f"{topic}: only {publisher.get_subscription_count()} of {count} "
                           f"subscribers after {timeout_s:.1f} s; publishing anyway")
            return not stop.wait(settle_s)

    def unmatched():
        return [p.topic_name for p in others
                if p is not None and p.get_subscription_count() < node.count_subscribers(p.topic_name)]

    # bounded on its own: a subscriber with an incompatible QoS (a TRANSIENT_LOCAL reader of a volatile
    # stream) is counted by the graph and never matched
    deadline = min(deadline, time.monotonic() + OTHER_READERS_WAIT_S)
    while node is not None and unmatched():
        if stop.wait(0.01):
            return False
        if time.monotonic() > deadline:
            logger.warning(f"{', '.join(unmatched())}: not matched with every subscriber the graph knows of "
                           "(an incompatible QoS?); publishing anyway")
            break
    return not stop.wait(settle_s)


#: CHOSEN: Python's thread switch interval in a node that paces what other threads compute or receive
#: [s]: at the default 5 ms a tick due now waits up to 5 ms for the interpreter, at each tick (measured:
#: median tick lag 16-20 ms on the flexible plant at 1x); 0.5 ms
SWITCH_INTERVAL_S = 5e-4


def short_thread_switches() -> None:
    """Switch threads every SWITCH_INTERVAL_S at most (for the whole process)."""
    if sys.getswitchinterval() > SWITCH_INTERVAL_S:
        sys.setswitchinterval(SWITCH_INTERVAL_S)


def computed_ahead(rows, stop: threading.Event):
    """The items of ``rows`` (an iterator: the plant's stream), computed by a thread of their own as fast as it
    goes, while the caller paces their publication: a chunk is computed while the one before waits for its
    due time (a plain generator would only compute it once the last tick before it was due). An exception
    in the iterator is raised here, where its item would have come; ``stop``, or the caller leaving the loop,
    ends the thread."""
    items: queue.Queue = queue.Queue()
    done, closed = object(), threading.Event()
    short_thread_switches()

    def produce():
        try:
            for item in rows:
                if stop.is_set() or closed.is_set():
                    return
                items.put((item, None))
            items.put((done, None))
        except BaseException as exc:  # noqa: BLE001 - handed to the consumer, raised there
            items.put((done, exc))

    thread = threading.Thread(target=produce, name="plant-ahead", daemon=True)
    thread.start()
    try:
        while True:
            try:
                item, exc = items.get(timeout=0.1)
            except queue.Empty:
                if stop.is_set():
                    return
                continue
            if item is done:
                if exc is not None:
                    raise exc
                return
            yield item
    finally:
        closed.set()
        thread.join(timeout=5.0)


class TickPublisher:
    """Paces a sequence of ticks in wall-clock time (or not at all).

    ``rate_hz`` > 0 paces ticks at that many per wall-clock second; 0 publishes as fast as
    possible: reliable delivery then rests on the publishers' deep history (STREAM_DEPTH),
    from which DDS resends whatever a subscriber missed. (Waiting for acknowledgements every
    few ticks was tried and dropped: across processes Fast DDS acknowledges only on its
    periodic heartbeat, about every 3 s.)
    """

    def __init__(self, rate_hz: float, stop: threading.Event, ok: Callable[[], bool] = lambda: True):
        self.rate_hz = float(rate_hz)
        self.stop = stop
        self.ok = ok
        self._t0 = None
        self._n = 0

    def tick(self, due_s: float | None = None) -> bool:
        """Call before publishing each tick; False once stopped (or ``ok()`` is false).

        ``due_s``: when this tick is due, in wall-clock seconds after the first tick (overrides
        the ``rate_hz`` pacing; None = paced by rate_hz, or not at all if it is 0).
        """
        if self.stop.is_set() or not self.ok():
            return False
        if self._t0 is None:
            self._t0 = time.monotonic()
        if due_s is None and self.rate_hz > 0:
            due_s = self._n / self.rate_hz
        if due_s is not None:
            delay = self._t0 + due_s - time.monotonic()
            if delay > 0 and self.stop.wait(delay):
                return False
        self._n += 1
        return not self.stop.is_set()

    def publish(self, publisher, msg, timeout_s: float = 30.0) -> None:
        """Publish, retrying while the DDS writer refuses (its history full of unacknowledged
        samples: it blocks about 100 ms, then fails); raises after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                publisher.publish(msg)
                return
            except Exception:  # noqa: BLE001 - rclpy's RCLError is not public API
                if self.stop.is_set() or not self.ok() or time.monotonic() > deadline:
                    raise


def make_executor(context=None):
    """The executor every node spins in: rclpy's EventsExecutor where this rclpy has it (Kilted on;
    the PyPI wheels here), else the SingleThreadedExecutor (Jazzy).

    Why: the SingleThreadedExecutor rebuilds its wait set in Python for every callback. Measured here,
    a node receiving 1 kHz of JointState spent 510-590 us of CPU per sample with it and 150 us with
    the EventsExecutor (whose loop is C++): half a core against a seventh, on a 2-core machine where
    the player, the plant and the monitor share the cores at 1x. ``DELTA_TWIN_EXECUTOR=single``
    chooses the SingleThreadedExecutor anyway (to compare, or where the experimental one misbehaves).
    """
    if os.environ.get("DELTA_TWIN_EXECUTOR", "").strip().lower() != "single":
        try:
            from rclpy.experimental import EventsExecutor
        except ImportError:                 # Jazzy's rclpy: not there
            pass
        else:
            return EventsExecutor(context=context)
    return SingleThreadedExecutor(context=context)


def run_node(factory: Callable[..., object], args=None) -> int:
    """What every executable's ``main`` does: loopback DDS, init, spin, clean shutdown.

    Uses the default context. SIGINT or SIGTERM ends the spin (a second one interrupts at once);
    so does the node setting ``finished``. Then the node is destroyed (which joins its threads)
    and only then is the context shut down: rclpy's own signal handler shuts the context down
    inside the signal, while the node's subscriptions still live, and a sample arriving in that
    gap crashed the recorder (SIGSEGV in a DDS thread while it wrote the bag's metadata).
    A node that cannot start (bad parameter or config) logs why and gives exit code 1.
    """
    # a crash in a native layer (Fast DDS, rcl) then prints the Python stack of every thread
    faulthandler.enable()
    confine_dds_to_loopback()
    stopping = threading.Event()

    def on_signal(_signum, _frame):
        if stopping.is_set():
            raise KeyboardInterrupt         # asked twice: stop now
        stopping.set()

    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    node = None
    executor = None
    code = 0
    try:
        try:
            node = factory()
        except (KeyboardInterrupt, ExternalShutdownException):
            raise
        except Exception as exc:  # noqa: BLE001 - startup errors: say why, exit 1
            if stopping.is_set() or not rclpy.ok():  # interrupted while starting
                return 0
            rclpy.logging.get_logger("delta_twin").error(f"cannot start: {type(exc).__name__}: {exc}")
            return 1
        # what start-up made (modules, the robot model, the plant) is kept out of every later garbage
        # collection: a full collection over it can pause a node for tens of milliseconds mid-motion
        gc.collect()
        gc.freeze()
        executor = make_executor()
        executor.add_node(node)
        while rclpy.ok() and not stopping.is_set() and not getattr(node, "finished", False):
            executor.spin_once(timeout_sec=0.1)
        code = int(getattr(node, "exit_code", 0))
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if executor is not None:
            executor.shutdown()
        if node is not None:
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return code

"""A plant run computed ahead, in a process of its own: the live twin's compute never shares Python's
interpreter lock with the thread that publishes it.

Measured in the ``plant`` node (S2, 1 kHz, real time): in a thread beside the publishing thread, each
chunk of the linearised flexible path took 2-2.5x its time alone (a publish with a subscriber holds
the lock for ~0.1 ms, five topics a tick at 1 kHz), and the twin fell up to 90 ms behind; in a
process of its own the chunks take their own time.

:class:`PlantProcess` starts one ``spawn`` process (no fork: the node runs DDS threads) that waits
for jobs: ``stream(cfg, command)`` sends the model and the command, and yields each (t, outputs)
as the process computes it (``Plant.stream``), read by a thread as fast as it comes so the process
never waits on a full pipe; the run's ``PlantResult`` is ``last_result`` afterwards. Rows due for
a drawing (every ``draw_period_s`` of sim time, as the node's markers) carry the plant's bodies
(``Plant.drawn_bodies``: a flexible rod bent) and ``"draw": True``. ``prepare(cfg)`` builds the next
motion's plant ahead (``Plant.from_config``: 10-15 ms; the first time for a model, after one throwaway
run that warms the process's code). An exception in the process
is raised where its row would have come. The process ends with :meth:`close`, or when its parent
dies (its end of the pipe closes).
"""
from __future__ import annotations

import gc
import itertools
import multiprocessing
import os
import pickle
import queue
import threading
import time
from typing import Iterator

from delta_twin.core.errors import SimulationError

#: CHOSEN: the process's niceness where the system allows it (root, or CAP_SYS_NICE): -5, ahead of the
#: default 0 of the other nodes, so that on a shared machine a chunk is computed before its ticks are due;
#: elsewhere it stays at the parent's
COMPUTE_NICENESS = -5
BLAS_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
#: how long ``stream`` waits for the process to start (imports: ~1-2 s here) before giving up [s]
START_TIMEOUT_S = 60.0


def _draw_due(t: float, next_draw: float | None, period: float | None) -> tuple[bool, float | None]:
    if period is None or period <= 0:
        return False, next_draw
    if next_draw is not None and t < next_draw - 1e-9:
        return False, next_draw
    return True, (t if next_draw is None else next_draw) + period


def flag_drawn(plant, rows, period_s: float | None):
    """The (t, row) of ``rows`` with the rows due for a drawing (the first, then every ``period_s`` of sim
    time) carrying the plant's bodies (``Plant.drawn_bodies``) and ``"draw": True``."""
    next_draw = None
    for t, row in rows:
        due, next_draw = _draw_due(t, next_draw, period_s)
        yield t, ({**plant.drawn_bodies(row), "draw": True} if due else row)


def _warm_up(plant_class, cfg) -> None:
    """One throwaway run of the config's own motion (0.1-0.3 s, once per model): the process's first
    real run then takes its usual time (measured: a first run in a fresh process came 10-20 ms later)."""
    from delta_twin.core.trajectory import QuinticTrajectory

    plant = plant_class.from_config(cfg)
    command = QuinticTrajectory.from_config(cfg).sample(1000.0)
    for batch in plant.stream_batches(command):
        for _t, row in batch[:1]:
            plant.drawn_bodies(row)


def _serve(conn) -> None:
    """The process: ('prepare', key, cfg) builds a plant ahead; ('run', job, key, cfg or None, command,
    period) streams a run as ('rows', job, [(t, row), ...]) ... ('done', job, result) or ('error', job, exc)
    (cfg None: the one sent before under key); ('cancel', job) ends a run early; None (or the parent gone)
    ends the process. Rows go out in the batches the plant computes at once (``Plant.stream_batches``):
    one pickling per batch."""
    from delta_twin.plant.loop import Plant

    try:        # ahead of the other processes on the cores, where allowed (the run is due in real time)
        os.setpriority(os.PRIO_PROCESS, 0, COMPUTE_NICENESS)
    except (OSError, AttributeError):
        pass
    configs, spare, pending, warmed = {}, None, [], set()
    conn.send(("ready",))
    while True:
        try:
            msg = pending.pop(0) if pending else conn.recv()
        except (EOFError, OSError):
            return
        if msg is None:
            return
        if msg[0] == "prepare":
            key, cfg = msg[1], msg[2]
            configs = {k: v for k, v in configs.items() if k > key - 8}
            configs[key] = cfg
            try:
                if key not in warmed:           # a first run in the process: its code paths warm
                    _warm_up(Plant, cfg)
                    if not warmed:
                        # what the imports and the first run made is kept out of later collections (as in
                        # every node: common.run_node): a full collection over it pauses a run mid-motion.
                        # Once only: a plant frozen and later dropped would never be freed
                        gc.collect()
                        gc.freeze()
                    warmed.add(key)
                spare = (key, Plant.from_config(cfg))
            except Exception:  # noqa: BLE001 - the run that needs it builds it again and reports the error
                spare = None
            continue
        if msg[0] != "run":
            continue
        _kind, job, key, cfg, command, period = msg
        cfg = configs.setdefault(key, cfg) if cfg is not None else configs[key]
        try:
            plant = spare[1] if spare is not None and spare[0] == key else Plant.from_config(cfg)
            spare = None
            rows, next_draw, cancelled = [], None, False
            wall0 = time.perf_counter()
            for batch in plant.stream_batches(command):
                out = []
                for t, row in batch:
                    rows.append((t, row))
                    due, next_draw = _draw_due(t, next_draw, period)
                    out.append((t, {**plant.drawn_bodies(row), "draw": True} if due else row))
                conn.send(("rows", job, out))
                while conn.poll():
                    other = conn.recv()
                    if other == ("cancel", job):
                        cancelled = True
                    elif other is None or other[0] != "cancel":
                        pending.append(other)
                if cancelled:
                    break
            if cancelled:
                conn.send(("cancelled", job))
            else:
                conn.send(("done", job, plant.result(rows, time.perf_counter() - wall0)))
        except Exception as exc:  # noqa: BLE001 - handed to the parent, raised there
            try:
                pickle.dumps(exc)
            except Exception:  # noqa: BLE001 - an exception that does not pickle goes as its text
                exc = SimulationError(f"{type(exc).__name__}: {exc}")
            conn.send(("error", job, exc))


class PlantProcess:
    """One process computing plant runs for a node (module docstring)."""

    def __init__(self):
        ctx = multiprocessing.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_serve, args=(child,), name="delta_twin-plant", daemon=True)
        # one BLAS thread in the process: the plant's matrices are small (69 x 69 at most), so more threads
        # only synchronise (6 % slower alone here, far worse while the other nodes share the cores)
        saved = {k: os.environ.get(k) for k in BLAS_THREAD_VARIABLES}
        os.environ.update({k: "1" for k in BLAS_THREAD_VARIABLES})
        try:
            self._proc.start()
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
        child.close()
        self._inbox: queue.Queue = queue.Queue()
        self._ready = threading.Event()
        self._send_lock = threading.Lock()
        self._jobs = itertools.count(1)
        self._keys: list = []               # (config, key) of the models sent
        self._key_ids = itertools.count(1)
        self.last_result = None
        self._reader = threading.Thread(target=self._read, name="plant-process-reader", daemon=True)
        self._reader.start()

    def wait_ready(self, timeout_s: float) -> bool:
        """Wait until the process has started (True), at most timeout_s."""
        return self._ready.wait(timeout_s)

    @property
    def ready(self) -> bool:
        """True once the process has started (a run before that waits for it)."""
        return self._ready.is_set()

    def _read(self) -> None:
        while True:
            try:
                msg = self._conn.recv()
            except (EOFError, OSError):
                self._inbox.put(("gone",))
                return
            if msg[0] == "ready":
                self._ready.set()
            else:
                self._inbox.put(msg)

    def _send(self, msg) -> None:
        with self._send_lock:
            self._conn.send(msg)

    def _key(self, cfg) -> int:
        """A number per distinct model (config object) sent: the process keeps its plant ahead by it."""
        for c, k in self._keys:
            if c is cfg:
                return k
        k = next(self._key_ids)
        self._keys = (self._keys + [(cfg, k)])[-8:]      # held: an id is never reused while kept
        return k

    def prepare(self, cfg) -> None:
        """Build the plant of ``cfg`` ahead, for the next ``stream`` of the same config."""
        self._send(("prepare", self._key(cfg), cfg))

    def stream(self, cfg, command, stop: threading.Event, draw_period_s: float | None = None
               ) -> Iterator[tuple[float, dict]]:
        """(t, outputs) of the run of ``cfg``'s plant over ``command``, as the process computes them."""
        if not self._ready.wait(START_TIMEOUT_S):
            raise SimulationError("the plant's process did not start")
        job = next(self._jobs)
        known = any(c is cfg for c, _k in self._keys)
        self._send(("run", job, self._key(cfg), None if known else cfg, command, draw_period_s))
        self.last_result = None
        finished = False
        try:
            while True:
                try:
                    msg = self._inbox.get(timeout=0.1)
                except queue.Empty:
                    if stop.is_set():
                        return
                    continue
                if msg[0] == "gone":
                    raise SimulationError("the plant's process ended")
                if msg[1] != job:
                    continue                    # what is left of a run cancelled before
                if msg[0] == "rows":
                    yield from msg[2]
                elif msg[0] == "done":
                    self.last_result = msg[2]
                    finished = True
                    return
                elif msg[0] == "error":
                    finished = True
                    raise msg[2]
                elif msg[0] == "cancelled":
                    finished = True
                    return
        finally:
            if not finished:
                try:
                    self._send(("cancel", job))
                except (OSError, ValueError):
                    pass

    def close(self, timeout_s: float = 5.0) -> None:
        try:
            self._send(None)
        except (OSError, ValueError):
            pass
        self._proc.join(timeout_s)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(timeout_s)
        self._conn.close()

"""Running nodes: the executor, stop requests by signal, the spin loop, the Jazzy main.

Measured choices (README "Performance", DEVELOPERS.md): rclpy's EventsExecutor is 1.5x
faster per step than the SingleThreadedExecutor, but its ``spin()`` busy-loops and does
not see SIGINT, so every loop here is ``spin_once(timeout_sec=...)``; rclpy's own signal
handlers shut the context down at once, after which nothing can be flushed or drained, so
the nodes run with ``SignalHandlerOptions.NO`` and a :class:`StopRequest`.

Ending is bounded (:data:`WIND_DOWN_TIMEOUT_S`): the executor lets go of the nodes'
entities before the nodes are destroyed (the EventsExecutor holds every subscription and
timer handle in use while it tracks them, so a node destroyed first is torn down only
inside ``executor.shutdown()``), and from the stop on a watchdog thread
(:func:`faulthandler.dump_traceback_later`, which needs no GIL) ends the process with
status 1 and every thread's stack on stderr if the wind-down, the teardown and the exit
have not finished by then: a process blocked in C (DDS teardown) is neither
interruptible by a second signal nor left for the supervisor's SIGKILL.
"""

from __future__ import annotations

import faulthandler
import io
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from types import FrameType
from typing import TextIO

import rclpy
from rclpy.context import Context
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.logging import get_logger
from rclpy.signals import SignalHandlerOptions

from formation_control.core.config import ConfigError, choice
from formation_control.ros import parameters
from formation_control.ros.names import EXECUTOR_ENV, EXECUTORS, EXIT_CONFIG, EXIT_OK
from formation_control.ros.node import FormationNode

#: Wall seconds from a node's stop (a signal, or its own end) to its process's exit, at most:
#: the flush (2 s) and drain (5 s) of :func:`wind_down`, the close and the teardown. Below
#: the supervisor's grace after SIGINT (``tools.run.supervisor.STOP_GRACE_S``).
WIND_DOWN_TIMEOUT_S = 9.0


def make_executor(kind: str | None = None, context: Context | None = None) -> Executor:
    """Return the executor ``kind`` (default: ``$FORMATION_CONTROL_EXECUTOR``, else events).

    ``events``: rclpy's EventsExecutor (C++ event queue); ``single_threaded``: the
    SingleThreadedExecutor, whose every wait walks all entities in Python. Only ever driven
    with ``spin_once(timeout_sec=...)``.
    """
    kind = choice(kind or os.environ.get(EXECUTOR_ENV) or 'events', EXECUTORS, EXECUTOR_ENV)
    if kind == 'events':
        return EventsExecutor(context=context)
    return SingleThreadedExecutor(context=context)


class StopRequest:
    """SIGINT/SIGTERM set a flag that the spin loop polls; a second signal interrupts."""

    def __init__(self) -> None:
        """Create an unset request."""
        self._event = threading.Event()
        self.signal_name: str | None = None

    def install(self) -> StopRequest:
        """Install the handlers for SIGINT and SIGTERM (main thread only); return self."""
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._handle)
        return self

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if self._event.is_set():
            raise KeyboardInterrupt
        self.signal_name = signal.Signals(signum).name
        self._event.set()

    def set(self) -> None:  # noqa: A003 (mirrors threading.Event)
        """Request a stop."""
        self._event.set()

    def is_set(self) -> bool:
        """Whether a stop was requested."""
        return self._event.is_set()


def spin_until_done(executor: Executor, nodes: Sequence[FormationNode],
                    stop: StopRequest, timeout_sec: float = 0.1) -> None:
    """Spin until a stop is requested or a node of ``nodes`` finished by itself."""
    while not stop.is_set() and all(n.exit_code is None for n in nodes):
        executor.spin_once(timeout_sec=timeout_sec)


#: Spins in a row that take no queued message before a draining node counts as drained.
DRAIN_IDLE_SPINS = 5


def wind_down(executor: Executor, nodes: Iterable[FormationNode],
              flush_timeout: float = 2.0, drain_timeout: float = 5.0) -> None:
    """Flush every node's publishers, let draining nodes take what is queued, close all."""
    nodes = list(nodes)
    if rclpy.ok(context=executor.context):
        deadline = time.monotonic() + flush_timeout
        for node in nodes:
            node.flush(deadline)
        if any(n.drains_input for n in nodes):
            # a spin that wrote nothing may have run a timer or another topic's callback:
            # drained once DRAIN_IDLE_SPINS spins in a row wrote nothing (or at the timeout)
            end, idle = time.monotonic() + drain_timeout, 0
            while time.monotonic() < end and idle < DRAIN_IDLE_SPINS:
                before = sum(n.pending_count for n in nodes)
                executor.spin_once(timeout_sec=0.05)
                idle = idle + 1 if sum(n.pending_count for n in nodes) == before else 0
    for node in nodes:
        node.close()


class LossyStream(io.TextIOBase):
    """A text stream that drops what it cannot write instead of raising.

    A node's stdout and stderr are files the orchestrator opened, on a disk that may fill
    up (or a pipe whose reader went away): a log line that cannot be written must not stop
    the control loop. Counts what it lost (``lost_chars``).
    """

    def __init__(self, stream: TextIO) -> None:
        """Wrap ``stream``."""
        super().__init__()
        self.stream = stream
        self.lost_chars = 0

    def __getattr__(self, name: str) -> object:
        """Anything else (``encoding``, ``buffer``, ...) is the wrapped stream's."""
        return getattr(self.stream, name)

    def writable(self) -> bool:
        """Writable, always (what cannot be written is dropped)."""
        return True

    def write(self, text: str) -> int:
        """Write ``text``, or count it as lost on OSError (ENOSPC, EPIPE, EIO)."""
        try:
            self.stream.write(text)
        except (OSError, ValueError):   # ValueError: the stream was closed
            self.lost_chars += len(text)
        return len(text)

    def flush(self) -> None:
        """Flush, dropping the buffered text on OSError."""
        try:
            self.stream.flush()
        except (OSError, ValueError):
            pass

    def fileno(self) -> int:
        """Return the wrapped stream's file descriptor."""
        return self.stream.fileno()

    def isatty(self) -> bool:
        """Return whether the wrapped stream is a terminal."""
        try:
            return self.stream.isatty()
        except (OSError, ValueError):
            return False


def guard_output_streams() -> None:
    """Make ``sys.stdout`` and ``sys.stderr`` lossy rather than fatal (idempotent)."""
    if not isinstance(sys.stdout, LossyStream):
        sys.stdout = LossyStream(sys.stdout)
    if not isinstance(sys.stderr, LossyStream):
        sys.stderr = LossyStream(sys.stderr)


def run_nodes(build: Callable[[list[FormationNode]], None], args: list[str] | None,
              logger_name: str, report_as: str | None = None) -> int:
    """Init rclpy, build the nodes, spin until the last one is done, wind down, shut down.

    ``build`` appends the nodes to the list it is given, the one whose end ends the run
    last (so that those built before a configuration error are destroyed too). Return the
    exit status: the last node's own (the plant's), 0 after a stop by signal, EXIT_CONFIG
    for a bad configuration (logged, naming the key; nothing spins). ``report_as``: the
    node name under which a refused configuration is published on /diagnostics, when no
    node was built.
    """
    guard_output_streams()
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = StopRequest().install()
    nodes: list[FormationNode] = []
    executor: Executor | None = None
    try:
        executor = make_executor()
        build(nodes)
        for node in nodes:
            executor.add_node(node)
        spin_until_done(executor, nodes[-1:], stop)
        bound_the_exit()
        wind_down(executor, nodes)
        last = nodes[-1].exit_code
        return last if last is not None else EXIT_OK
    except ConfigError as exc:
        get_logger(logger_name).error(f'bad configuration: {exc}')
        # the node whose constructor refused its configuration reports it itself: a
        # stand-in of the same name would clash with it ("Publisher already registered")
        refused = [n for n in FormationNode.created if n not in nodes]
        if refused and not nodes:
            report_config_error_of(refused[-1], str(exc))
        elif not nodes and report_as is not None:
            report_config_error(report_as, str(exc))
        for node in refused:
            node.destroy_node()
        return EXIT_CONFIG
    except (KeyboardInterrupt, ExternalShutdownException):
        return EXIT_OK
    finally:
        bound_the_exit()
        if executor is not None:
            executor.shutdown(timeout_sec=0)     # lets go of the entities: then destroy
        for node in nodes:
            node.close()
            node.destroy_node()
        rclpy.try_shutdown()


_exit_bounded = False


def bound_the_exit(timeout_s: float = WIND_DOWN_TIMEOUT_S) -> None:
    """End the process (status 1, stacks on stderr) if it still runs in ``timeout_s`` s.

    Armed once per process (a later call keeps the first deadline); the watchdog is a C
    thread, so it fires even while the main thread is blocked in C holding the GIL.
    """
    global _exit_bounded
    if not _exit_bounded:
        _exit_bounded = True
        try:
            faulthandler.dump_traceback_later(timeout_s, exit=True)
        except (OSError, ValueError, RuntimeError, AttributeError):
            pass        # no stderr file descriptor: it cannot write there, nor watch


def run_node(factory: Callable[[], FormationNode], args: list[str] | None,
             node_name: str, usage: Callable[[], str] | None = None) -> int:
    """Jazzy-style main of one node: :func:`run_nodes` with that node alone.

    With ``-h``/``--help`` before ``--ros-args`` it prints ``usage()`` and returns 0 without
    starting ROS. ``args``: the command line with the program name (default ``sys.argv``).
    """
    if usage is not None and printed_usage(args, usage):
        return EXIT_OK
    return run_nodes(lambda nodes: nodes.append(factory()), args, node_name,
                     report_as=node_name)


def printed_usage(args: list[str] | None, usage: Callable[[], str]) -> bool:
    """Print ``usage()`` if the command line (default ``sys.argv``) asks for it; return that."""
    argv = list(sys.argv if args is None else args)
    if not parameters.wants_help(argv[1:]):
        return False
    sys.stdout.write(usage())
    sys.stdout.flush()
    return True


def report_config_error_of(node: FormationNode, message: str) -> None:
    """Publish an ERROR on /diagnostics for ``node``, which refused its configuration.

    Best effort, as :func:`report_config_error`.
    """
    from formation_control.ros import health

    try:
        hardware = node.get_namespace().strip('/') or node.get_name()
        health.publish_config_error(node, hardware, message)
    except Exception:  # noqa: BLE001 (reporting only)
        pass


def report_config_error(node_name: str, message: str) -> None:
    """Publish an ERROR on /diagnostics for a node that refused its configuration.

    A stand-in node of the same name (and namespace, from the command line's remapping)
    publishes it; see ``health.publish_config_error``. Best effort: a failure here must not
    hide the configuration error itself.
    """
    from formation_control.ros import health

    try:
        node = rclpy.create_node(node_name)
    except Exception:  # noqa: BLE001 (reporting only)
        return
    try:
        hardware = node.get_namespace().strip('/') or node_name
        health.publish_config_error(node, hardware, message)
    except Exception:  # noqa: BLE001
        pass
    finally:
        node.destroy_node()


"""Helpers shared by the tests that talk to a mapper process over real DDS."""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable, Iterator


def wait_for(pred: Callable[[], bool], timeout: float, proc=None, what: str = "") -> bool:
    """Poll ``pred`` every 50 ms for ``timeout`` s; fail at once if ``proc`` (the mapper) exits."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if pred():
            return True
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"mapper exited with {proc.returncode} while waiting for {what}")
        time.sleep(0.05)
    return False


@contextlib.contextmanager
def spun_node(name: str) -> Iterator[tuple[object, object]]:
    """An rclpy node in its own context, spun by a background executor: ``(node, context)``."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node(name, context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    t = threading.Thread(target=ex.spin, daemon=True)
    t.start()
    try:
        yield node, ctx
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=ctx)


def subscribe_diagnostics(node, mapper_name: str, into: dict) -> None:
    """Subscribe ``node`` to ``/diagnostics``; ``into`` keeps the latest value of every key of the
    statuses whose name contains ``mapper_name`` (the mapper's counters, as strings)."""
    from diagnostic_msgs.msg import DiagnosticArray

    def on_msg(m) -> None:
        for st in m.status:
            if mapper_name in st.name:
                into.update({kv.key: kv.value for kv in st.values})

    node.create_subscription(DiagnosticArray, "/diagnostics", on_msg, 10)


def call(node, srv_type, name: str, timeout: float = 20.0):
    """Call service ``name`` with an empty request; the response."""
    cli = node.create_client(srv_type, name)
    assert cli.wait_for_service(timeout_sec=timeout), f"service {name} not available"
    fut = cli.call_async(srv_type.Request())
    assert wait_for(fut.done, timeout, what=name)
    return fut.result()


def stop_mapper(proc, timeout_s: float = 30.0) -> None:
    """SIGINT the mapper process (it finishes its frame and exits); kill it after ``timeout_s``."""
    from bags.golden import stop_mapper as stop

    stop(proc, timeout_s)

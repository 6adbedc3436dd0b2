"""Shared helpers of the tests that talk to a mapper process over real DDS."""

from __future__ import annotations

import contextlib
import threading
import time


def wait_for(pred, timeout, proc=None, what=""):
    """Poll ``pred()`` every 50 ms for ``timeout`` s; fail early when ``proc`` exits."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if pred():
            return True
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"mapper exited with {proc.returncode} while waiting for {what}")
        time.sleep(0.05)
    return False


def call(node, srv_type, name, timeout=20.0):
    """Call service ``name`` with an empty request; the response."""
    cli = node.create_client(srv_type, name)
    assert cli.wait_for_service(timeout_sec=timeout), f"service {name} not available"
    fut = cli.call_async(srv_type.Request())
    assert wait_for(fut.done, timeout, what=name)
    return fut.result()


@contextlib.contextmanager
def spinning_node(name: str):
    """``(node, context)``: a test node in its own rclpy context, spun on a daemon thread."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node(name, context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    threading.Thread(target=ex.spin, daemon=True).start()
    try:
        yield node, ctx
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=ctx)

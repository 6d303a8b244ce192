"""Which node on the bus the CAN libraries' log lines are about (no ROS).

canopen's SDO client logs "Transfer aborted by client with code 0x05040000" and "No SDO response
received" without the node it was talking to, and a bridge with eight drives left the reader to
guess which one did not answer. The bridge's cores say whom they talk to with ``talking_to``;
agv_hw_bridge.ros_logging adds it to a library line logged meanwhile in the same thread (a log
handler runs in the thread of the call that logs)."""

from __future__ import annotations

import contextlib
import contextvars

_peer: contextvars.ContextVar = contextvars.ContextVar("agv_can_peer", default=None)


@contextlib.contextmanager
def talking_to(peer: str):
    """Lines the CAN libraries log inside this block name ``peer`` (e.g. "drive_2R (node 4 on bus
    traction)")."""
    token = _peer.set(peer)
    try:
        yield
    finally:
        _peer.reset(token)


def current_peer() -> str | None:
    """The peer of the innermost ``talking_to`` block of this thread, None outside one."""
    return _peer.get()

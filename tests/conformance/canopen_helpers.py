"""Small helpers the conformance tests share: a thread-safe frame recorder
and the CiA 402 statusword decoding (as CiA 402 defines it; the same masks
as python-canopen's `State402.SW_MASK`)."""

import threading
import time

import pytest

from conftest import PATIENCE_S

# (mask, value) of each CiA 402 state in the statusword.
STATES = {
    "NOT READY TO SWITCH ON": (0x4F, 0x00),
    "SWITCH ON DISABLED": (0x4F, 0x40),
    "READY TO SWITCH ON": (0x6F, 0x21),
    "SWITCHED ON": (0x6F, 0x23),
    "OPERATION ENABLED": (0x6F, 0x27),
    "QUICK STOP ACTIVE": (0x6F, 0x07),
    "FAULT REACTION ACTIVE": (0x4F, 0x0F),
    "FAULT": (0x4F, 0x08),
}


def state_of(statusword: int) -> str:
    for name, (mask, value) in STATES.items():
        if statusword & mask == value:
            return name
    return f"UNKNOWN (0x{statusword:04X})"


class Recorder:
    """Collects (can_id, data) of subscribed frames, in arrival order."""

    def __init__(self):
        self._frames = []
        self._cond = threading.Condition()

    def __call__(self, can_id, data, timestamp):
        with self._cond:
            self._frames.append((can_id, bytes(data)))
            self._cond.notify_all()

    def subscribe(self, network, *can_ids):
        for c in can_ids:
            network.subscribe(c, self)
        return self

    def frames(self, can_id=None):
        with self._cond:
            return [f for f in self._frames if can_id is None or f[0] == can_id]

    def clear(self):
        with self._cond:
            self._frames.clear()

    def wait_for(self, predicate, what: str):
        """Waits until `predicate(frames)` holds; fails saying `what` did not come."""
        deadline = time.monotonic() + PATIENCE_S
        with self._cond:
            while not predicate(self._frames):
                left = deadline - time.monotonic()
                if left <= 0:
                    pytest.fail(f"{what} did not come; frames seen: {self._frames[-20:]}")
                self._cond.wait(left)
            return list(self._frames)

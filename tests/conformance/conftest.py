"""Fixtures of the conformance suite: the stack's binaries, drive-emu on a
free loopback port, and python-canopen networks on the cannelloni bus.

Binaries come from $HAND_STACK_BIN_DIR (tests/conformance.rs passes the
directory cargo built them in), else target/debug of this repository.
Every wait has a generous limit that only a broken peer reaches; no test
asserts a duration.
"""

import os
import pathlib
import subprocess
import sys
import threading

import canopen
import pytest

sys.path.insert(0, str(pathlib.Path(__file__).parent))

from cannelloni_bus import CannelloniBus  # noqa: E402

REPO = pathlib.Path(__file__).resolve().parents[2]
# Far beyond any healthy exchange; reached only when something is broken.
PATIENCE_S = 30.0


def bin_dir() -> pathlib.Path:
    env = os.environ.get("HAND_STACK_BIN_DIR")
    return pathlib.Path(env) if env else REPO / "target" / "debug"


def binary(name: str) -> pathlib.Path:
    path = bin_dir() / name
    if not path.is_file():
        pytest.fail(
            f"{path} is missing: build the stack's binaries with `cargo build --workspace --bins`, "
            "or point HAND_STACK_BIN_DIR at them"
        )
    return path


class Process:
    """A started binary whose stderr is collected, stopped on teardown."""

    def __init__(self, args):
        self.args = [str(a) for a in args]
        self.proc = subprocess.Popen(
            self.args,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        self.stderr_lines = []
        self._reader = threading.Thread(target=self._read_stderr, daemon=True)
        self._reader.start()

    def _read_stderr(self):
        for line in self.proc.stderr:
            self.stderr_lines.append(line.rstrip("\n"))

    def stderr(self) -> str:
        return "\n".join(self.stderr_lines)

    def stop(self):
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=PATIENCE_S)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._reader.join(timeout=PATIENCE_S)


@pytest.fixture
def processes():
    """Starts binaries; every one is stopped (SIGTERM, then SIGKILL) at the end."""
    started = []

    def start(args):
        p = Process(args)
        started.append(p)
        return p

    yield start
    for p in reversed(started):
        p.stop()


class Emulator:
    """drive-emu on a free loopback port, its peer the python-canopen bus."""

    def __init__(self, process: Process, address: str, network: canopen.Network, bus: CannelloniBus):
        self.process = process
        self.address = address
        self.network = network
        self.bus = bus


@pytest.fixture
def drive_emu(processes):
    """A factory: `drive_emu(*extra_args, before_start=callback)` starts
    drive-emu with `--peer` set to a fresh cannelloni bus, so that its
    boot-up messages reach the bus whenever they go out (`tell_peer=False`:
    without, as a gateway that learns its peer); `before_start(network)`
    adds nodes and subscriptions before the first frame can arrive."""
    networks = []

    def start(*extra, before_start=None, tell_peer=True):
        bus = CannelloniBus("127.0.0.1:0")
        host, port = bus.local_address
        network = canopen.Network(bus)
        networks.append(network)
        if before_start is not None:
            before_start(network)
        network.connect()
        peer = ["--peer", f"{host}:{port}"] if tell_peer else []
        p = processes([binary("drive-emu"), "--listen", "127.0.0.1:0", *peer, "--duration-s", "300", *extra])
        line = p.proc.stdout.readline().strip()
        prefix = "drive-emu: listening on "
        if not line.startswith(prefix):
            p.stop()
            pytest.fail(f"drive-emu did not say where it listens: {line!r}\n{p.stderr()}")
        address = line[len(prefix):]
        learnt = bus.peer
        bus.set_peer(address)
        # A boot-up message may have taught the bus its peer already: the same address.
        assert learnt in (None, bus.peer), (learnt, address)
        return Emulator(p, address, network, bus)

    yield start
    for n in networks:
        n.disconnect()

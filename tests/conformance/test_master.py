"""The project's CiA 402 master, through the real stack (`supervisor run
--backend canopen --drive-udp`), against eight standard python-canopen
slave nodes (slaves.py) behind a cannelloni endpoint: what the master
configured, checked on the slave side.

Without drive-emu there is no simulated hand, hence no ground truth for
the simulated camera: the object's pose (θ_o, d_n, d_t) is NaN in the
report all run long and the grasp cannot be judged. The run proceeds on
the shipped emulator configuration all the same (exit 0, no failure) and
stops in order at the end of `--duration`, which is what this test needs.
"""

import json
import os
import subprocess
import tomllib

import canopen
import pytest

import drive_od as od
from cannelloni_bus import CannelloniBus
from conftest import PATIENCE_S, REPO, binary
from slaves import Drive402Slave, MasterHeartbeat

NODES = range(1, 9)
CONFIG = REPO / "supervisor" / "configs" / "canopen-emulator.toml"


@pytest.fixture
def slave_bus():
    bus = CannelloniBus("127.0.0.1:0")
    network = canopen.Network(bus)
    # Distinct encoder readings, so that a TPDO of one node passed off as
    # another's would show.
    slaves = [Drive402Slave(network, n, position=100 * n) for n in NODES]
    master = MasterHeartbeat(network, 0x7F)
    network.connect()
    yield bus, slaves, master
    network.disconnect()


def run_stack(bus, out, duration="2"):
    host, port = bus.local_address
    args = [
        binary("supervisor"),
        "run",
        "--backend",
        "canopen",
        "--drive-udp",
        f"{host}:{port}",
        "--config",
        CONFIG,
        "--out",
        out,
        "--duration",
        duration,
        "--instance",
        f"conf-{os.getpid()}-master",
    ]
    return subprocess.run(
        [str(a) for a in args], capture_output=True, text=True, timeout=10 * PATIENCE_S
    )


def in_order(sequence, wanted):
    """Whether `wanted` occurs in `sequence` in this order (not necessarily adjacent)."""
    it = iter(sequence)
    return all(any(x == w for x in it) for w in wanted)


def test_the_master_configures_and_runs_standard_slaves(slave_bus, tmp_path):
    bus, slaves, master = slave_bus
    out = tmp_path / "report"
    run = run_stack(bus, out)
    assert run.returncode == 0, run.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["run"]["failure"] is None, summary["run"]
    can = summary["canopen"]
    assert can["enabled_at_start"] == 8, can
    # No stop: every slave's TPDO came each cycle and its heartbeat (the
    # library's producer, 0x1017 as the master wrote it) kept coming, or
    # the master would have stopped every drive within 100 ms.
    assert can["stop_reason"] is None, can
    assert can["emergencies"] == [], can
    cfg = tomllib.loads((out / "config.toml").read_text())["plant"]["canopen"]

    for s in slaves:
        n = s.id
        # NMT: reset node (once, to all), start, and at the orderly stop, stop.
        assert s.nmt_commands == [0x81, 0x01, 0x02], (n, s.nmt_commands)
        assert s.nmt_state == "STOPPED", n
        # The configuration the master wrote, read from the slave's dictionary.
        assert s.value(0x1006) == round(cfg["cycle_period_ms"] * 1000), n
        assert s.value(0x1017) == cfg["drive_heartbeat_ms"], n
        assert s.value(0x1016, 1) == cfg["master_node_id"] << 16 | cfg["master_heartbeat_timeout_ms"], n
        assert s.value(0x6007) == cfg["abort_connection_option"], n
        # The reaction to a lost master: quick stop on the torque ramp.
        assert s.value(0x605A) == cfg["quick_stop_option"], n
        assert s.value(0x6087) == cfg["torque_slope_per_mille_per_s"], n
        assert s.value(0x6060) == od.MODE_CST, n
        assert s.value(0x6061) == od.MODE_CST, n
        assert s.value(0x1400, 1) == 0x200 + n, "RPDO1 valid on its default COB-ID"
        assert s.value(0x1400, 2) == 1
        assert [s.value(0x1600, k) for k in range(s.value(0x1600, 0) + 1)] == [2, *od.MASTER_RPDO1], n
        assert s.value(0x1800, 1) & 0x8000_07FF == 0x180 + n, "TPDO1 valid on its default COB-ID"
        assert s.value(0x1800, 2) == 1
        assert [s.value(0x1A00, k) for k in range(s.value(0x1A00, 0) + 1)] == [3, *od.MASTER_TPDO1], n
        # The PDOs were mapped by the CiA 301 procedure: invalid while mapped.
        writes = [(i, sub) for i, sub, _ in s.sdo_writes]
        assert in_order(writes, [(0x1400, 1), (0x1600, 0), (0x1600, 1), (0x1600, 2), (0x1600, 0), (0x1400, 1)]), n
        assert in_order(writes, [(0x1800, 1), (0x1A00, 0), (0x1A00, 1), (0x1A00, 3), (0x1A00, 0), (0x1800, 1)]), n
        # CiA 402: walked up to Operation enabled, then disabled at the stop.
        assert in_order(
            s.states,
            ["SWITCH ON DISABLED", "READY TO SWITCH ON", "SWITCHED ON", "OPERATION ENABLED"],
        ), (n, s.states)
        assert s.states.index("OPERATION ENABLED") == 3, (n, s.states)
        assert s.states[-1] == "SWITCH ON DISABLED", (n, s.states)
        assert "QUICK STOP ACTIVE" not in s.states and "FAULT" not in s.states, (n, s.states)
        # The cyclic exchange: an RPDO acted on and a TPDO answered at every SYNC of the run.
        assert len(s.torques_applied) >= can["syncs_in_run"], (n, len(s.torques_applied), can)
        assert s.tpdos_sent >= can["syncs_in_run"], (n, s.tpdos_sent, can)
        assert any(t != 0 for t in s.torques_applied), "the holding torques reach the drive"
    # The report says what the orderly stop left each slave in.
    assert can["drive_states_at_end"] == [
        f"node {s.id}: Switch on disabled (statusword 0x{s.value(0x6041):04X}), NMT Stopped"
        for s in slaves
    ], can["drive_states_at_end"]
    # The master's heartbeat, with its state Operational, reached the slaves.
    assert len(master.states) > 0 and set(master.states) == {0x05}, master.states[:10]
    # Every wire pulls: the bias tension gives every motor a positive torque.
    assert all(s.torques_applied[-1] > 0 for s in slaves), [s.torques_applied[-1] for s in slaves]

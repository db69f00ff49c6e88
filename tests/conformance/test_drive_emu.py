"""python-canopen's master (RemoteNode, its SDO client, NMT, PDO, SYNC,
EMCY, BaseNode402) against the real drive-emu binary over cannelloni UDP.

Each test starts its own drive-emu. Frame counts are made exact with an
SDO round trip as a barrier: the emulator answers frames in order on one
socket, so when the answer to an SDO request sent after N SYNCs is in,
every TPDO of those SYNCs is in too.
"""

import struct
import time

import canopen
import pytest
from canopen.profiles.p402 import BaseNode402
from canopen.sdo import SdoAbortedError

import drive_od as od
from canopen_helpers import Recorder, state_of
from conftest import PATIENCE_S

NODES = range(1, 9)


def remote(network, node_id, cls=canopen.RemoteNode):
    node = cls(node_id, od.drive_dictionary(node_id))
    network.add_node(node)
    # Generous: the machine is shared; a lost answer fails after this.
    node.sdo.RESPONSE_TIMEOUT = PATIENCE_S / 3
    return node


def u32(node, index, sub=0):
    return struct.unpack("<I", node.sdo.upload(index, sub).ljust(4, b"\0"))[0]


def barrier(node):
    """An SDO round trip: every frame the emulator sent before is in."""
    node.sdo.upload(0x1000, 0)


def abort_code(call):
    with pytest.raises(SdoAbortedError) as e:
        call()
    return e.value.code


def booted(network, recorder, node_ids):
    recorder.subscribe(network, *[0x700 + n for n in node_ids])


@pytest.fixture
def emu_with_boot(drive_emu):
    """drive-emu with a recorder of every node's 0x700 frames from the start."""

    def start(*args):
        rec = Recorder()
        emu = drive_emu(*args, before_start=lambda net: booted(net, rec, NODES))
        rec.wait_for(
            lambda fs: {c for c, d in fs if d == b"\x00"} == {0x700 + n for n in NODES},
            "the boot-up message (0x700 + node, data 00) of every drive",
        )
        return emu, rec

    return start


def test_boot_up_of_every_drive(emu_with_boot):
    _, rec = emu_with_boot()
    boot_ups = [c for c, d in rec.frames() if d == b"\x00"]
    assert sorted(boot_ups) == [0x700 + n for n in NODES]


def test_boot_up_announced_to_a_peer_learnt_later(drive_emu):
    """Without --peer the emulator learns its master from the first frame,
    however late: the boot-up messages must reach that master then."""
    rec = Recorder()
    emu = drive_emu(before_start=lambda net: booted(net, rec, NODES), tell_peer=False)
    # A master that comes late: half a second after start-up (a setup, not
    # a measurement), its first frame is its own heartbeat.
    time.sleep(0.5)
    assert rec.frames() == [], "nothing can reach a peer not yet known"
    emu.network.send_message(0x77F, b"\x05")
    rec.wait_for(
        lambda fs: {c for c, d in fs if d == b"\x00"} == {0x700 + n for n in NODES},
        "the boot-up message of every drive, once the master is known",
    )


def test_nmt_state_changes_and_heartbeat(emu_with_boot):
    emu, rec = emu_with_boot()
    node = remote(emu.network, 3)
    node.sdo[0x1017].raw = 20
    assert node.sdo[0x1017].raw == 20
    rec.wait_for(lambda fs: fs.count((0x703, b"\x7f")) >= 3, "three pre-operational heartbeats of node 3")

    for state, code in [("OPERATIONAL", 0x05), ("STOPPED", 0x04), ("PRE-OPERATIONAL", 0x7F)]:
        rec.clear()
        node.nmt.state = state
        rec.wait_for(lambda fs: (0x703, bytes([code])) in fs, f"a heartbeat of node 3 saying {state}")
        assert node.nmt.wait_for_heartbeat(PATIENCE_S) == state
    # The other drives were not addressed: still pre-operational, silent.
    assert rec.frames(0x704) == []

    rec.clear()
    node.nmt.state = "RESET"
    rec.wait_for(lambda fs: (0x703, b"\x00") in fs, "node 3's boot-up after NMT reset node")
    # Reset node restores 0x1017 to its default (0: no heartbeat).
    assert node.sdo[0x1017].raw == 0


def test_expedited_sdo_identity_and_modes(emu_with_boot):
    emu, _ = emu_with_boot()
    for n in NODES:
        node = remote(emu.network, n)
        assert u32(node, 0x1000) == od.DEVICE_TYPE
        assert node.sdo.upload(0x1018, 0) == b"\x04"
        assert [u32(node, 0x1018, s) for s in range(1, 5)] == [
            od.VENDOR_ID,
            od.PRODUCT_CODE,
            od.REVISION,
            od.serial_number(n),
        ]
        assert node.sdo[0x1018][1].raw == od.VENDOR_ID
        assert node.sdo[0x6502].raw == od.SUPPORTED_MODES
        assert node.sdo[0x6502].raw & 1 << 9, "cyclic synchronous torque supported"
        node.sdo.download(0x6060, 0, bytes([od.MODE_CST]))
        assert node.sdo[0x6060].raw == od.MODE_CST
        assert node.sdo[0x6061].raw == od.MODE_CST


def test_sdo_abort_codes(emu_with_boot):
    emu, _ = emu_with_boot()
    node = remote(emu.network, 5)
    assert abort_code(lambda: node.sdo.upload(0x2000, 0)) == 0x0602_0000  # object does not exist
    assert abort_code(lambda: node.sdo.upload(0x1018, 9)) == 0x0609_0011  # sub-index does not exist
    assert abort_code(lambda: node.sdo.download(0x1018, 1, b"\1\0\0\0")) == 0x0601_0002  # read only
    assert abort_code(lambda: node.sdo.download(0x6041, 0, b"\0\0")) == 0x0601_0002
    assert abort_code(lambda: node.sdo.download(0x6060, 0, b"\x0a\x00")) == 0x0607_0010  # length
    # Mode 4 (profile torque) is not in 0x6502: value range.
    assert abort_code(lambda: node.sdo.download(0x6060, 0, b"\x04")) == 0x0609_0030
    # The refused writes left the values alone.
    assert node.sdo[0x6060].raw == 0
    assert node.sdo[0x1018][1].raw == od.VENDOR_ID


def test_segmented_sdo_download_and_upload(emu_with_boot):
    """CiA 301 segmented transfer (python-canopen: force_segment, and an
    upload of an object larger than 4 bytes, 0x1008)."""
    emu, _ = emu_with_boot()
    node = remote(emu.network, 4)
    node.sdo.download(0x1017, 0, struct.pack("<H", 50), force_segment=True)
    assert node.sdo[0x1017].raw == 50
    node.sdo.download(0x6060, 0, bytes([od.MODE_CST]), force_segment=True)
    assert node.sdo[0x6061].raw == od.MODE_CST
    # A read-only object refused in the segmented protocol too.
    assert abort_code(lambda: node.sdo.download(0x1018, 1, b"\1\0\0\0", force_segment=True)) == 0x0601_0002
    # Manufacturer device name: a VISIBLE_STRING, uploaded in segments.
    name = node.sdo.upload(0x1008, 0)
    assert len(name) > 4 and name.decode("ascii").isprintable(), name


def test_an_abandoned_segmented_upload_is_aborted_by_the_drive(emu_with_boot):
    """A client that stops in the middle of a segmented transfer: the drive
    aborts it with 0x05040000 (SDO protocol timed out, CiA 301) once its
    server has waited its timeout, and the channel then serves
    python-canopen's SDO client from the start."""
    emu, _ = emu_with_boot()
    responses = Recorder().subscribe(emu.network, 0x583)
    # By hand on the bus: initiate the upload of the device name (0x1008),
    # take its first segment, then go silent.
    emu.network.send_message(0x603, bytes([0x40, 0x08, 0x10, 0, 0, 0, 0, 0]))
    responses.wait_for(lambda fs: len(fs) >= 1, "the initiate response")
    emu.network.send_message(0x603, bytes([0x60, 0, 0, 0, 0, 0, 0, 0]))
    responses.wait_for(lambda fs: len(fs) >= 3, "the first segment, then the drive's abort")
    (_, initiate), (_, segment), (_, abort) = responses.frames()[:3]
    assert initiate[0] == 0x41 and initiate[1:4] == b"\x08\x10\x00", initiate.hex()
    assert segment[0] & 0x10 == 0 and segment[0] & 0x01 == 0, segment.hex()
    assert abort[:4] == b"\x80\x08\x10\x00", abort.hex()
    assert struct.unpack("<I", abort[4:8])[0] == 0x0504_0000
    # Exactly one abort, and the next transfer starts afresh.
    node = remote(emu.network, 3)
    name = node.sdo.upload(0x1008, 0)
    assert name.startswith(segment[1:8]), (name, segment.hex())
    assert [d[0] for _, d in responses.frames()].count(0x80) == 1, responses.frames()


def map_pdos(node, tpdo_objects, rpdo_objects, trans_type=1):
    node.tpdo.read()
    node.rpdo.read()
    for pdo, objects, cob in [(node.tpdo[1], tpdo_objects, 0x180), (node.rpdo[1], rpdo_objects, 0x200)]:
        pdo.clear()
        for index in objects:
            pdo.add_variable(index)
        pdo.trans_type = trans_type if pdo is node.tpdo[1] else 1
        pdo.cob_id = cob + node.id
        pdo.enabled = True
    node.tpdo.save()
    node.rpdo.save()


def test_pdo_mapping_read_and_write(emu_with_boot):
    emu, _ = emu_with_boot()
    node = remote(emu.network, 2)
    node.tpdo.read()
    assert not node.tpdo[1].enabled, "drive-emu starts with TPDO1 invalid"
    map_pdos(node, [0x6041, 0x6064, 0x6077], [0x6040, 0x6071])
    # Read back over SDO, entry by entry.
    assert node.sdo[0x1A00][0].raw == 3
    assert [node.sdo[0x1A00][s].raw for s in (1, 2, 3)] == od.MASTER_TPDO1
    assert node.sdo[0x1800][1].raw & 0x8000_07FF == 0x182
    assert node.sdo[0x1800][2].raw == 1
    assert node.sdo[0x1600][0].raw == 2
    assert [node.sdo[0x1600][s].raw for s in (1, 2)] == od.MASTER_RPDO1
    assert node.sdo[0x1400][1].raw & 0x8000_07FF == 0x202
    # And through python-canopen's own reading of the configuration.
    node.tpdo.read()
    assert [v.index for v in node.tpdo[1].map] == [0x6041, 0x6064, 0x6077]
    assert node.tpdo[1].enabled and node.tpdo[1].trans_type == 1
    # An object that is not TPDO-mappable (rated torque) is refused.
    node.tpdo[1].clear()
    node.tpdo[1].add_variable(0x6076)
    assert abort_code(node.tpdo[1].save) == 0x0604_0041


def count_tpdos_over_syncs(emu, node, syncs):
    rec = Recorder().subscribe(emu.network, 0x180 + node.id)
    barrier(node)
    rec.clear()
    for _ in range(syncs):
        emu.network.sync.transmit()
    barrier(node)
    return rec.frames()


@pytest.mark.parametrize("trans_type, syncs, expected", [(1, 10, 10), (4, 12, 3), (240, 240, 1)])
def test_sync_triggers_tpdos_every_nth_sync(emu_with_boot, trans_type, syncs, expected):
    emu, _ = emu_with_boot()
    node = remote(emu.network, 6)
    map_pdos(node, [0x6041, 0x6064, 0x6077], [0x6040, 0x6071], trans_type)
    node.nmt.state = "OPERATIONAL"
    frames = count_tpdos_over_syncs(emu, node, syncs)
    assert len(frames) == expected, frames
    status, position, torque = struct.unpack("<HiH", frames[-1][1])
    assert state_of(status) == "SWITCH ON DISABLED"
    assert position == struct.unpack("<i", node.sdo.upload(0x6064, 0))[0]
    assert torque == 0


def test_tpdo_transmission_type_0_on_sync_after_a_change(emu_with_boot):
    """Acyclic synchronous: sent at a SYNC only when the mapped data changed."""
    emu, _ = emu_with_boot()
    node = remote(emu.network, 7)
    map_pdos(node, [0x6041], [0x6040, 0x6071], trans_type=0)
    assert node.sdo[0x1800][2].raw == 0
    node.nmt.state = "OPERATIONAL"
    count_tpdos_over_syncs(emu, node, 2)  # whatever goes out on entering Operational
    assert count_tpdos_over_syncs(emu, node, 5) == [], "no change, no TPDO"
    rec = Recorder().subscribe(emu.network, 0x187)
    node.sdo[0x6040].raw = 0x0006  # shutdown: Switch on disabled -> Ready to switch on
    barrier(node)
    assert rec.frames() == [], "acyclic synchronous waits for the SYNC"
    frames = count_tpdos_over_syncs(emu, node, 5)
    assert len(frames) == 1, frames
    assert state_of(struct.unpack("<H", frames[0][1])[0]) == "READY TO SWITCH ON"


@pytest.mark.parametrize("trans_type", [254, 255])
def test_tpdo_event_driven_types_send_on_change(emu_with_boot, trans_type):
    emu, _ = emu_with_boot()
    node = remote(emu.network, 8)
    map_pdos(node, [0x6041], [0x6040, 0x6071], trans_type=trans_type)
    assert node.sdo[0x1800][2].raw == trans_type
    node.nmt.state = "OPERATIONAL"
    rec = Recorder().subscribe(emu.network, 0x188)

    def states():
        return [state_of(struct.unpack("<H", d)[0]) for _, d in rec.frames()]

    # Whether a TPDO goes out on entering Operational is the device's
    # choice; from the first change on, one TPDO per change.
    node.sdo[0x6040].raw = 0x0006
    rec.wait_for(lambda fs: "READY TO SWITCH ON" in states(), "a TPDO carrying Ready to switch on after the change")
    node.sdo[0x6040].raw = 0x0007
    rec.wait_for(lambda fs: "SWITCHED ON" in states(), "a TPDO carrying Switched on after the change")
    seen = len(rec.frames())
    for _ in range(5):
        emu.network.sync.transmit()
    barrier(node)
    assert len(rec.frames()) == seen, "event-driven TPDOs ignore the SYNC"
    after = states()[states().index("READY TO SWITCH ON"):]
    assert after == ["READY TO SWITCH ON", "SWITCHED ON"], "one TPDO per change"


def test_reserved_transmission_types_are_refused(emu_with_boot):
    emu, _ = emu_with_boot()
    node = remote(emu.network, 1)
    for t in (241, 251):
        assert abort_code(lambda: node.sdo.download(0x1800, 2, bytes([t]))) == 0x0609_0030, t
    assert node.sdo[0x1800][2].raw == 0xFF


def walk_to_operation_enabled(emu, node_ids):
    """Every drive through BaseNode402 to Operation enabled in mode 10,
    with SYNC and the RPDOs running."""
    nodes = []
    for n in node_ids:
        node = remote(emu.network, n, BaseNode402)
        node.TIMEOUT_SWITCH_STATE_FINAL = PATIENCE_S
        node.TIMEOUT_SWITCH_STATE_SINGLE = PATIENCE_S / 3
        node.TIMEOUT_SWITCH_OP_MODE = PATIENCE_S / 3
        node.TIMEOUT_CHECK_TPDO = PATIENCE_S / 3
        node.TIMEOUT_RESET_FAULT = PATIENCE_S / 3
        # Added after the boot-up: the node's NMT state is known once commanded.
        node.nmt.state = "PRE-OPERATIONAL"
        map_pdos(node, [0x6041, 0x6061, 0x6064], [0x6040, 0x6060, 0x6071])
        node.setup_402_state_machine(read_pdos=True)
        nodes.append(node)
    emu.network.sync.start(0.004)
    for node in nodes:
        node.nmt.state = "OPERATIONAL"
        node.rpdo[1]["Target torque"].raw = 0
        node.rpdo[1].start(0.004)
    for node in nodes:
        node.check_statusword()
        assert node.state == "SWITCH ON DISABLED"
        node.op_mode = "CYCLIC SYNCHRONOUS TORQUE"
        assert node.op_mode == "CYCLIC SYNCHRONOUS TORQUE"
        node.state = "OPERATION ENABLED"
    return nodes


def test_cia402_state_machine_to_operation_enabled_in_mode_10(emu_with_boot):
    emu, _ = emu_with_boot()
    nodes = walk_to_operation_enabled(emu, NODES)
    for node in nodes:
        assert node.state == "OPERATION ENABLED"
        assert state_of(node.sdo[0x6041].raw) == "OPERATION ENABLED"
        assert node.sdo[0x6061].raw == od.MODE_CST
    # And back down: shutdown, then disable voltage.
    node = nodes[0]
    node.state = "READY TO SWITCH ON"
    node.state = "SWITCH ON DISABLED"
    assert state_of(node.sdo[0x6041].raw) == "SWITCH ON DISABLED"


def emcy_with_code(node, code, since=0):
    """The first EMCY with `code` in the node's log from entry `since` on,
    waited for if not in yet (python-canopen's `emcy.wait` waits for a new
    one only, and misses one that came before the call)."""
    deadline = time.monotonic() + PATIENCE_S
    with node.emcy.emcy_received:
        while True:
            found = [e for e in node.emcy.log[since:] if e.code == code]
            if found:
                return found[0]
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            node.emcy.emcy_received.wait(left)


def overcurrent_fault(emu_with_boot):
    emu, _ = emu_with_boot("--overcurrent-node", "3", "--overcurrent-at-s", "0.02")
    nodes = walk_to_operation_enabled(emu, NODES)
    faulted = nodes[2]
    emcy = emcy_with_code(faulted, 0x2310)
    assert emcy is not None, "no EMCY 0x2310 (overcurrent) from node 3"
    assert emcy.register & 0x01, "error register: generic error"
    faulted.check_statusword()
    assert faulted.state == "FAULT"
    assert faulted.sdo[0x603F].raw == 0x2310
    assert faulted.sdo[0x1001].raw & 0x03 == 0x03, "generic + current error bits"
    return emu, nodes, faulted


def test_emcy_on_injected_overcurrent_and_fault_reset(emu_with_boot):
    emu, nodes, faulted = overcurrent_fault(emu_with_boot)
    faulted.reset_from_fault()
    faulted.state = "OPERATION ENABLED"
    assert state_of(faulted.sdo[0x6041].raw) == "OPERATION ENABLED"
    assert faulted.sdo[0x603F].raw == 0
    assert faulted.sdo[0x1001].raw == 0
    # Only the faulted drive sent an EMCY.
    assert all(n.emcy.log == [] for n in nodes if n is not faulted)


def test_emcy_error_reset_after_fault_reset(emu_with_boot):
    """CiA 301: when the error is cleared the node sends EMCY 0x0000."""
    emu, nodes, faulted = overcurrent_fault(emu_with_boot)
    assert [e.code for e in faulted.emcy.active] == [0x2310]
    before = len(faulted.emcy.log)
    faulted.reset_from_fault()
    reset = emcy_with_code(faulted, 0x0000, since=before)
    assert reset is not None, "no EMCY 0x0000 (error reset) after the fault reset"
    assert reset.register == 0
    assert faulted.emcy.active == []


def test_node_guarding_is_answered(emu_with_boot):
    """CiA 301 node guarding: an RTR on 0x700 + node is answered with the
    NMT state and a toggle bit that alternates, starting at 0."""
    emu, _ = emu_with_boot()
    node = remote(emu.network, 2)
    rec = Recorder().subscribe(emu.network, 0x702)
    barrier(node)
    rec.clear()
    for _ in range(3):
        emu.network.send_message(0x702, b"", remote=True)
        barrier(node)
    assert [d for _, d in rec.frames()] == [b"\x7f", b"\xff", b"\x7f"]
    node.nmt.state = "OPERATIONAL"
    emu.network.send_message(0x702, b"", remote=True)
    barrier(node)
    assert rec.frames()[-1][1][0] & 0x7F == 0x05

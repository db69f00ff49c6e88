"""Standard CANopen slave nodes for the project's master: python-canopen
`LocalNode`s (its object dictionary, SDO server and heartbeat producer)
with what that library leaves to the application, written here to CiA 301
and CiA 402:

- boot-up on NMT reset node / reset communication (the library's NMT slave
  changes state on a remote reset but sends no boot-up message), the
  communication objects back to their defaults;
- a minimal CiA 402 state machine (controlword -> statusword), mode 10
  accepted only as 0x6502 says, 0x6061 following 0x6060;
- synchronous PDOs: RPDO data latched and acted on at the next SYNC, the
  TPDO sampled at every n-th SYNC by its transmission type and mapping.

Every SDO write, NMT command, state and applied target torque is recorded
for the test to assert what the master did.
"""

import struct
import threading

from canopen import LocalNode
from canopen.sdo import SdoAbortedError

import drive_od as od

CW_FAULT_RESET = 0x0080

STATUSWORD = {
    "SWITCH ON DISABLED": 0x0040,
    "READY TO SWITCH ON": 0x0021,
    "SWITCHED ON": 0x0023,
    "OPERATION ENABLED": 0x0027,
    "QUICK STOP ACTIVE": 0x0007,
    "FAULT": 0x0008,
}
# Bit 9 (remote): the drive obeys the controlword.
REMOTE = 0x0200

NMT_OPERATIONAL = 5


def next_state(state: str, controlword: int, previous_controlword: int) -> str:
    """The CiA 402 device control state machine (transitions 2..12, 15, 16)."""
    if state == "FAULT":
        rising = controlword & CW_FAULT_RESET and not previous_controlword & CW_FAULT_RESET
        return "SWITCH ON DISABLED" if rising else "FAULT"
    if controlword & CW_FAULT_RESET:
        return state
    if controlword & 0x0002 == 0:  # disable voltage: 7, 9, 10, 12
        return "SWITCH ON DISABLED"
    if controlword & 0x0004 == 0:  # quick stop: 11 from Operation enabled, else 7, 10
        return "QUICK STOP ACTIVE" if state in ("OPERATION ENABLED", "QUICK STOP ACTIVE") else "SWITCH ON DISABLED"
    if controlword & 0x000F == 0x0006:  # shutdown: 2, 6, 8
        return "READY TO SWITCH ON" if state != "QUICK STOP ACTIVE" else state
    if controlword & 0x000F == 0x0007:  # switch on: 3, 5
        return "SWITCHED ON" if state in ("READY TO SWITCH ON", "SWITCHED ON", "OPERATION ENABLED") else state
    if controlword & 0x000F == 0x000F:  # enable operation: 4, 16; switch on + enable operation: 3 + 4
        return "OPERATION ENABLED" if state != "SWITCH ON DISABLED" else state
    return state


class Drive402Slave:
    """One drive: a LocalNode with the drive dictionary and the behaviour
    above. `position` is its constant encoder reading."""

    def __init__(self, network, node_id: int, position: int = 0):
        self.id = node_id
        self.node = LocalNode(node_id, od.drive_dictionary(node_id))
        network.add_node(self.node)
        self.network = network
        self.lock = threading.RLock()
        self.position = position
        self.sdo_writes = []  # (index, sub, bytes) in order
        self.nmt_commands = []  # command bytes addressed to this node
        self.states = ["SWITCH ON DISABLED"]
        self.torques_applied = []  # target torques acted on in Operation enabled
        self.syncs = 0
        self.tpdos_sent = 0
        self.master_heartbeats = 0
        self._controlword = 0
        self._latched = None
        self._sync_count = 0
        self.node.add_write_callback(self._on_write)
        self.node.add_read_callback(self._on_read)
        network.subscribe(0x000, self._on_nmt)
        network.subscribe(0x080, self._on_sync)
        network.subscribe(0x200 + node_id, self._on_rpdo)
        # Pre-operational without a boot-up message: the bus has no peer
        # before the master's first frame, and the master resets every node
        # first anyway.
        self.node.nmt.send_command(0x80)

    # --- the dictionary -------------------------------------------------

    def value(self, index: int, sub: int = 0) -> int:
        obj = self.node.object_dictionary[index]
        if sub or not hasattr(obj, "data_type"):
            obj = obj[sub]
        return obj.decode_raw(self.node.get_data(index, sub))

    @property
    def state(self) -> str:
        return self.states[-1]

    @property
    def nmt_state(self) -> str:
        return self.node.nmt.state

    def _statusword(self) -> int:
        return STATUSWORD[self.state] | REMOTE

    def _torque_actual(self) -> int:
        if self.state == "OPERATION ENABLED" and self.value(0x6060) == od.MODE_CST:
            return self.value(0x6071)
        return 0

    def _on_read(self, index, subindex, od):
        with self.lock:
            if index == 0x6041:
                return self._statusword()
            if index == 0x6061:
                return self.value(0x6060)
            if index == 0x6064:
                return self.position
            if index == 0x6077:
                return self._torque_actual()
            if index == 0x6040:
                return self._controlword
        return None

    def _on_write(self, index, subindex, od, data):
        with self.lock:
            value = od.decode_raw(data)
            if index == 0x6060 and not (1 <= value <= 32 and self.value(0x6502) & 1 << (value - 1)):
                raise SdoAbortedError(0x0609_0030)
            if index in (0x1600, 0x1A00) and subindex == 0:
                self._check_mapping(index, value)
            self.sdo_writes.append((index, subindex, bytes(data)))
            if index == 0x6040:
                self._controlword_in(value)

    def _check_mapping(self, index, count):
        comm = 0x1400 if index == 0x1600 else 0x1800
        if not self.value(comm, 1) & 0x8000_0000:
            raise SdoAbortedError(0x0800_0022)  # CiA 301: map only an invalid PDO
        if count > 8:
            raise SdoAbortedError(0x0609_0031)
        bits = sum(self.value(index, s) & 0xFF for s in range(1, count + 1))
        if bits > 64:
            raise SdoAbortedError(0x0604_0042)

    def _controlword_in(self, word):
        new = next_state(self.state, word, self._controlword)
        self._controlword = word
        if new != self.state:
            self.states.append(new)

    # --- NMT --------------------------------------------------------------

    def _on_nmt(self, can_id, data, timestamp):
        command, target = data[0], data[1]
        if target not in (0, self.id):
            return
        with self.lock:
            self.nmt_commands.append(command)
            if command in (0x81, 0x82):
                # Reset node / communication: the communication objects (and
                # on reset node the application's) back to their defaults,
                # then the boot-up message and Pre-operational.
                keep = {} if command == 0x81 else {
                    i: v for i, v in self.node.data_store.items() if i >= 0x2000
                }
                self.node.data_store.clear()
                self.node.data_store.update(keep)
                if command == 0x81:
                    self.states = ["SWITCH ON DISABLED"]
                    self._controlword = 0
                self._latched = None
                self._sync_count = 0
                self.node.nmt.stop_heartbeat()
                self.node.nmt.send_command(0x81)  # state 0, sends the boot-up
                self.node.nmt.send_command(0x80)  # Pre-operational, heartbeat per 0x1017

    # --- PDOs ----------------------------------------------------------------

    def _operational(self):
        return self.node.nmt._state == NMT_OPERATIONAL

    def _on_rpdo(self, can_id, data, timestamp):
        with self.lock:
            cob = self.value(0x1400, 1)
            if not self._operational() or cob & 0x8000_0000 or cob & 0x7FF != can_id:
                return
            self._latched = bytes(data)

    def _apply_rpdo(self, data):
        at = 0
        for s in range(1, self.value(0x1600, 0) + 1):
            entry = self.value(0x1600, s)
            index, sub, size = entry >> 16, (entry >> 8) & 0xFF, (entry & 0xFF) // 8
            raw = data[at : at + size]
            at += size
            if index == 0x6040:
                self._controlword_in(struct.unpack("<H", raw)[0])
            else:
                self.node.data_store.setdefault(index, {})[sub] = raw
            if index == 0x6071 and self.state == "OPERATION ENABLED":
                self.torques_applied.append(struct.unpack("<h", raw)[0])

    def _tpdo(self):
        payload = b""
        for s in range(1, self.value(0x1A00, 0) + 1):
            entry = self.value(0x1A00, s)
            index, sub, size = entry >> 16, (entry >> 8) & 0xFF, (entry & 0xFF) // 8
            payload += self.node.get_data(index, sub)[:size]
        return payload

    def _on_sync(self, can_id, data, timestamp):
        with self.lock:
            self.syncs += 1
            if not self._operational():
                return
            if self._latched is not None:
                self._apply_rpdo(self._latched)
                self._latched = None
            cob = self.value(0x1800, 1)
            kind = self.value(0x1800, 2)
            if cob & 0x8000_0000 or not 1 <= kind <= 240:
                return
            self._sync_count += 1
            if self._sync_count % kind:
                return
            payload = self._tpdo()
        self.network.send_message(cob & 0x7FF, payload)
        self.tpdos_sent += 1


class MasterHeartbeat:
    """Counts the master's heartbeats (0x700 + its node id) and their states."""

    def __init__(self, network, master_node_id: int):
        self.states = []
        network.subscribe(0x700 + master_node_id, self._on)

    def _on(self, can_id, data, timestamp):
        self.states.append(data[0])

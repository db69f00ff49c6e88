"""The object dictionary of a CiA 402 servo drive in cyclic synchronous
torque mode, built in code: what the project's master reads and writes
(crates/hand-io/src/canopen/mod.rs, `obj`), with the access rights and
types of CiA 301 / CiA 402.

python-canopen uses it on both sides: as the `RemoteNode` dictionary with
which its master talks to drive-emu, and as the `LocalNode` dictionary of
the standard slave nodes the project's master configures. The defaults are
drive-emu's, so that the master's identity check accepts the slaves.
"""

from canopen import ObjectDictionary
from canopen.objectdictionary import ODArray, ODRecord, ODVariable
from canopen.objectdictionary import datatypes as dt

# drive-emu's identity (crates/hand-io/src/canopen/master.rs: EMULATOR_*):
# "HAND" in ASCII, not a CiA-assigned vendor id.
VENDOR_ID = 0x4841_4E44
PRODUCT_CODE = 0x0000_0402
REVISION = 0x0001_0000
# 0x6502: cyclic synchronous torque (bit 9), velocity (8), position (7).
SUPPORTED_MODES = 1 << 9 | 1 << 8 | 1 << 7
# 0x1000: CiA 402 drive (0x0192), servo (0x0002 in the additional info).
DEVICE_TYPE = 0x0002_0192
RATED_TORQUE_MNM = 30

MODE_CST = 10


def serial_number(node_id: int) -> int:
    """0x1018:4 as drive-emu numbers its drives."""
    return 0x0000_1000 + node_id


def _var(name, index, sub, data_type, access, default=None):
    v = ODVariable(name, index, sub)
    v.data_type = data_type
    v.access_type = access
    v.default = default
    return v


def _record(od, name, index, members):
    r = ODRecord(name, index)
    r.add_member(_var("Highest sub-index supported", index, 0, dt.UNSIGNED8, "const", len(members)))
    for sub, (mname, data_type, access, default) in enumerate(members, start=1):
        r.add_member(_var(mname, index, sub, data_type, access, default))
    od.add_object(r)


def _pdo_comm(od, index, cob_id, transmit):
    members = [
        ("COB-ID", dt.UNSIGNED32, "rw", cob_id | 0x8000_0000),
        ("Transmission type", dt.UNSIGNED8, "rw", 0xFF),
    ]
    if transmit:
        members += [
            ("Inhibit time", dt.UNSIGNED16, "rw", 0),
            ("Reserved", dt.UNSIGNED8, "rw", 0),
            ("Event timer", dt.UNSIGNED16, "rw", 0),
        ]
    _record(od, "RPDO1 communication" if not transmit else "TPDO1 communication", index, members)


def _pdo_map(od, index, name):
    # A RECORD, as CiA 301 defines the PDO mapping parameter (python-canopen
    # writes the entries of a record's members; of an ARRAY only as many as
    # the device's sub-index 0 says, which is 0 while the mapping is cleared).
    r = ODRecord(name, index)
    r.add_member(_var("Number of mapped objects", index, 0, dt.UNSIGNED8, "rw", 0))
    for sub in range(1, 9):
        r.add_member(_var(f"Mapped object {sub}", index, sub, dt.UNSIGNED32, "rw", 0))
    od.add_object(r)


def drive_dictionary(node_id: int) -> ObjectDictionary:
    """The dictionary of drive `node_id` (1..127)."""
    od = ObjectDictionary()
    od.node_id = node_id
    for var in [
        _var("Device type", 0x1000, 0, dt.UNSIGNED32, "ro", DEVICE_TYPE),
        _var("Error register", 0x1001, 0, dt.UNSIGNED8, "ro", 0),
        _var("Communication cycle period", 0x1006, 0, dt.UNSIGNED32, "rw", 0),
        _var("Producer heartbeat time", 0x1017, 0, dt.UNSIGNED16, "rw", 0),
        _var("Abort connection option code", 0x6007, 0, dt.INTEGER16, "rw", 1),
        _var("Error code", 0x603F, 0, dt.UNSIGNED16, "ro", 0),
        # The stop reactions (CiA 402 option codes, with their usual
        # defaults) and the torque ramp of a quick stop in torque mode.
        _var("Quick stop option code", 0x605A, 0, dt.INTEGER16, "rw", 2),
        _var("Halt option code", 0x605D, 0, dt.INTEGER16, "rw", 1),
        _var("Fault reaction option code", 0x605E, 0, dt.INTEGER16, "rw", 2),
        _var("Torque slope", 0x6087, 0, dt.UNSIGNED32, "rw", 0),
        _var("Controlword", 0x6040, 0, dt.UNSIGNED16, "rw", 0),
        _var("Statusword", 0x6041, 0, dt.UNSIGNED16, "ro", 0x0040),
        _var("Modes of operation", 0x6060, 0, dt.INTEGER8, "rw", 0),
        _var("Modes of operation display", 0x6061, 0, dt.INTEGER8, "ro", 0),
        _var("Position actual value", 0x6064, 0, dt.INTEGER32, "ro", 0),
        _var("Target torque", 0x6071, 0, dt.INTEGER16, "rw", 0),
        _var("Motor rated torque", 0x6076, 0, dt.UNSIGNED32, "ro", RATED_TORQUE_MNM),
        _var("Torque actual value", 0x6077, 0, dt.INTEGER16, "ro", 0),
        _var("Supported drive modes", 0x6502, 0, dt.UNSIGNED32, "ro", SUPPORTED_MODES),
    ]:
        od.add_object(var)
    consumer = ODArray("Consumer heartbeat time", 0x1016)
    consumer.add_member(_var("Number of entries", 0x1016, 0, dt.UNSIGNED8, "ro", 1))
    consumer.add_member(_var("Consumer heartbeat time 1", 0x1016, 1, dt.UNSIGNED32, "rw", 0))
    od.add_object(consumer)
    _record(
        od,
        "Identity",
        0x1018,
        [
            ("Vendor-ID", dt.UNSIGNED32, "ro", VENDOR_ID),
            ("Product code", dt.UNSIGNED32, "ro", PRODUCT_CODE),
            ("Revision number", dt.UNSIGNED32, "ro", REVISION),
            ("Serial number", dt.UNSIGNED32, "ro", serial_number(node_id)),
        ],
    )
    _pdo_comm(od, 0x1400, 0x200 + node_id, transmit=False)
    _pdo_map(od, 0x1600, "RPDO1 mapping")
    _pdo_comm(od, 0x1800, 0x180 + node_id, transmit=True)
    _pdo_map(od, 0x1A00, "TPDO1 mapping")
    return od


def mapping_entry(index: int, sub: int, bits: int) -> int:
    """A PDO mapping entry: index << 16 | sub << 8 | length in bits."""
    return index << 16 | sub << 8 | bits


# What the project's master maps (crates/hand-io/src/canopen/pdo.rs).
MASTER_RPDO1 = [mapping_entry(0x6040, 0, 16), mapping_entry(0x6071, 0, 16)]
MASTER_TPDO1 = [
    mapping_entry(0x6041, 0, 16),
    mapping_entry(0x6064, 0, 32),
    mapping_entry(0x6077, 0, 16),
]

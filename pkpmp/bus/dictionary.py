"""The drives' object dictionary: EDS files, the PDO layout pkpmp configures, the DBC generated from it.

Every frame layout of the drive bus comes from here. The host maps, by SDO at start-up,

| PDO | COB-ID | objects (little endian) | bytes |
|---|---|---|---|
| RPDO1 (host -> drive) | 0x200 + node | controlword 0x6040 u16, target position 0x607A i32 | 6 |
| TPDO1 (drive -> host) | 0x180 + node | statusword 0x6041 u16, position actual value 0x6064 i32 | 6 |

both synchronous (transmission type 1: the drive applies the RPDO and answers with the TPDO at
every SYNC). SYNC (0x080) carries no counter. The bit lengths and signedness of the mapped objects
come from the EDS; :func:`dbc_text` writes the same layout (plus SYNC, EMCY, heartbeat and NMT) as a
DBC file for cantools or any CAN tool (shipped as ``pkpmp/bus/pkpmp.dbc``; a test regenerates it
from the shipped EDS and finds it equal), and :func:`decode_pdo` decodes a frame by a mapping read
back from a drive.

Facts relied on (python-canopen 2.4.1, read in its source, ``canopen/objectdictionary/eds.py``):
``canopen.import_od(path, node_id)`` parses an EDS with :mod:`configparser`; a value it cannot
read (a bad number, ``$NODEID`` anywhere but as a prefix) is skipped with a log message, never
raised, so :func:`load_eds` checks the objects pkpmp needs itself. ``$NODEID`` is only understood
as a prefix (``$NODEID+0x80000300``).
"""

from __future__ import annotations

import configparser
import functools
import logging
import struct
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import canopen
from canopen.objectdictionary import datatypes
from canopen.pdo import PdoBase, PdoMap

from pkpmp.bus import layout as L
from pkpmp.errors import ConfigError

__all__ = [
    "EdsPath",
    "EdsSpec",
    "eds_per_node",
    "pdo_maps",
    "DRIVE_EDS",
    "RPDO_OBJECTS",
    "TPDO_OBJECTS",
    "MappedObject",
    "PdoLayout",
    "configured_layouts",
    "dbc_text",
    "decode_pdo",
    "load_eds",
    "LIMIT_OBJECTS",
    "period_frames",
]

#: the shipped EDS of the fake drives: a generic CiA 402 servo
DRIVE_EDS = Path(__file__).with_name("cia402_servo.eds")
#: an EDS file
EdsPath = str | Path
#: the EDS of every drive, or one per drive
EdsSpec = EdsPath | Sequence[EdsPath]

#: what the host maps into RPDO1 and TPDO1 of every drive (index, subindex)
RPDO_OBJECTS = ((0x6040, 0), (0x607A, 0))
TPDO_OBJECTS = ((0x6041, 0), (0x6064, 0))

#: objects pkpmp reads or writes on every drive: (index, subindex) -> (data type, access needed, why)
REQUIRED = {
    (0x1017, 0): (datatypes.UNSIGNED16, "w", "producer heartbeat time"),
    (0x1400, 1): (datatypes.UNSIGNED32, "w", "RPDO1 COB-ID"),
    (0x1400, 2): (datatypes.UNSIGNED8, "w", "RPDO1 transmission type"),
    (0x1600, 0): (datatypes.UNSIGNED8, "w", "RPDO1 mapping count"),
    (0x1600, 1): (datatypes.UNSIGNED32, "w", "RPDO1 first mapped object"),
    (0x1600, 2): (datatypes.UNSIGNED32, "w", "RPDO1 second mapped object"),
    (0x1800, 1): (datatypes.UNSIGNED32, "w", "TPDO1 COB-ID"),
    (0x1800, 2): (datatypes.UNSIGNED8, "w", "TPDO1 transmission type"),
    (0x1A00, 0): (datatypes.UNSIGNED8, "w", "TPDO1 mapping count"),
    (0x1A00, 1): (datatypes.UNSIGNED32, "w", "TPDO1 first mapped object"),
    (0x1A00, 2): (datatypes.UNSIGNED32, "w", "TPDO1 second mapped object"),
    (0x6040, 0): (datatypes.UNSIGNED16, "w", "controlword"),
    (0x6041, 0): (datatypes.UNSIGNED16, "r", "statusword"),
    (0x6060, 0): (datatypes.INTEGER8, "w", "modes of operation"),
    (0x6064, 0): (datatypes.INTEGER32, "r", "position actual value"),
    (0x6065, 0): (datatypes.UNSIGNED32, "w", "following error window"),
    (0x607A, 0): (datatypes.INTEGER32, "w", "target position"),
    (0x60C2, 1): (datatypes.UNSIGNED8, "w", "interpolation time period value"),
    (0x60C2, 2): (datatypes.INTEGER8, "w", "interpolation time index"),
}

#: the drive-side limits the host writes at start-up where the EDS has them (CiA 402 position control
#: function): the software position limits [counts] and the maximum profile velocity [counts/s]. A drive
#: whose EDS lacks them is run without that barrier, and the start-up says so.
LIMIT_OBJECTS = {
    (0x607D, 1): (datatypes.INTEGER32, "w", "min position limit"),
    (0x607D, 2): (datatypes.INTEGER32, "w", "max position limit"),
    (0x607F, 0): (datatypes.UNSIGNED32, "w", "max profile velocity"),
}


def pdo_maps(pdos: PdoBase) -> dict[int, PdoMap]:
    """A node's RPDO or TPDO maps by number (python-canopen types ``PdoBase.map`` as optional; its RPDO and
    TPDO services always set it)."""
    return {} if pdos.map is None else dict(pdos.map.items())


def find_object(
    od: canopen.ObjectDictionary, index: int, subindex: int = 0
) -> canopen.objectdictionary.ODVariable | None:
    """The variable at (index, subindex) of ``od``, or ``None``."""
    obj = od.get(index) if hasattr(od, "get") else None
    if obj is None:
        return None
    if isinstance(obj, canopen.objectdictionary.ODVariable):
        return obj if subindex == 0 else None
    return obj.get(subindex) if hasattr(obj, "get") else None


def load_eds(path: EdsPath, node_id: int) -> canopen.ObjectDictionary:
    """The object dictionary of node ``node_id`` described by the EDS at ``path``.

    Raises:
        ConfigError: the file is missing or unreadable, is not an EDS, lacks (or mistypes) an object
            pkpmp needs (:data:`REQUIRED`), or mistypes a limit object it has (:data:`LIMIT_OBJECTS`); the
            message names the file and the object.
    """
    path = Path(path)
    if not path.is_file():
        what = "is a folder, not a file" if path.is_dir() else "does not exist"
        raise ConfigError(f"EDS file {path} {what}; give the drive's EDS (pkpmp ships {DRIVE_EDS.name})")
    quiet = logging.getLogger("canopen")  # its parser logs what it skips; the checks below say it once
    level = quiet.level
    quiet.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings():  # canopen 2.4 calls the deprecated Logger.warn
            warnings.simplefilter("ignore", DeprecationWarning)
            od = canopen.import_od(str(path), node_id)
    except (configparser.Error, UnicodeDecodeError, OSError, ValueError, KeyError, TypeError) as e:
        first = str(e).splitlines()[0][:160] if str(e) else type(e).__name__
        raise ConfigError(f"EDS file {path} cannot be read as an EDS: {first}") from e
    finally:
        quiet.setLevel(level)
    if len(od) == 0:
        raise ConfigError(f"EDS file {path} describes no objects: not an EDS (sections like [1000], [6040])")
    for (index, sub), (dtype, access, why) in (REQUIRED | LIMIT_OBJECTS).items():
        obj = find_object(od, index, sub)
        where = f"0x{index:04X}" + (f" sub {sub}" if sub else "")
        if obj is None and (index, sub) in LIMIT_OBJECTS:
            continue  # optional: the master says the drive has no such barrier
        if obj is None:
            raise ConfigError(f"EDS file {path} lacks object {where} ({why}), which pkpmp configures on every drive")
        if obj.data_type != dtype:
            raise ConfigError(
                f"EDS file {path}: object {where} ({why}) has data type 0x{obj.data_type:04X}, "
                f"CiA 402 says 0x{dtype:04X}"
            )
        if (access == "w" and not obj.writable) or (access == "r" and not obj.readable):
            raise ConfigError(
                f"EDS file {path}: object {where} ({why}) is {obj.access_type!r}; pkpmp needs to "
                + ("write" if access == "w" else "read")
                + " it"
            )
    return od


@dataclass(frozen=True)
class MappedObject:
    """One object mapped into a PDO: where it sits in the frame and how to read it."""

    index: int
    subindex: int
    name: str
    offset: int  # [bit]
    bits: int
    signed: bool


@dataclass(frozen=True)
class PdoLayout:
    """A PDO's COB-ID and its mapped objects, in frame order."""

    name: str
    cob_id: int
    objects: tuple[MappedObject, ...]

    @property
    def n_bytes(self) -> int:
        return (sum(o.bits for o in self.objects) + 7) // 8

    def codec(self) -> struct.Struct:
        """A ``struct.Struct`` packing the mapped objects' integers in frame order (little endian).

        Raises:
            ConfigError: an object is not byte-aligned or not 8, 16 or 32 bits (then use :func:`decode_pdo`).
        """
        formats = {8: "b", 16: "h", 32: "i"}
        if any(o.offset % 8 or o.bits not in formats for o in self.objects):
            raise ConfigError(f"{self.name}: mapped objects are not whole bytes of 8, 16 or 32 bits")
        return struct.Struct(
            "<" + "".join(formats[o.bits] if o.signed else formats[o.bits].upper() for o in self.objects)
        )

    @classmethod
    def from_pdo_map(cls, name: str, pdo_map: PdoMap) -> PdoLayout:
        """From a python-canopen ``PdoMap`` (as read from a drive with ``PdoMap.read()``)."""
        if pdo_map.cob_id is None:
            raise ConfigError(f"{name}: the PDO has no COB-ID (it was not read from the node)")
        return cls(
            name,
            int(pdo_map.cob_id),
            tuple(
                MappedObject(
                    v.index,
                    v.subindex,
                    v.name,
                    int(v.offset or 0),
                    int(v.length or 0),
                    v.od.data_type in datatypes.SIGNED_TYPES,
                )
                for v in pdo_map.map
                if v.length
            ),
        )

    @classmethod
    def from_od(
        cls, name: str, od: canopen.ObjectDictionary, cob_id: int, objects: Sequence[tuple[int, int]]
    ) -> PdoLayout:
        """The layout of ``objects`` ((index, subindex), ...) mapped in order, sizes from ``od``."""
        out, offset = [], 0
        for index, sub in objects:
            obj = find_object(od, index, sub)
            if obj is None:
                raise ConfigError(f"{name}: the object dictionary has no object 0x{index:04X}:{sub}")
            out.append(MappedObject(index, sub, obj.name, offset, len(obj), obj.data_type in datatypes.SIGNED_TYPES))
            offset += len(obj)
        return cls(name, cob_id, tuple(out))


def decode_pdo(layout: PdoLayout, data: bytes) -> dict[tuple[int, int], int]:
    """The integer value of every mapped object of ``layout`` in the frame ``data``."""
    raw = int.from_bytes(bytes(data), "little")
    values = {}
    for o in layout.objects:
        v = (raw >> o.offset) & ((1 << o.bits) - 1)
        if o.signed and v >= 1 << (o.bits - 1):
            v -= 1 << o.bits
        values[(o.index, o.subindex)] = v
    return values


def configured_layouts(od: canopen.ObjectDictionary, node_id: int) -> tuple[PdoLayout, PdoLayout]:
    """RPDO1 and TPDO1 as pkpmp maps them on node ``node_id`` (COB-IDs of the predefined connection set)."""
    return (
        PdoLayout.from_od(f"RPDO1_{node_id}", od, L.RPDO1_BASE + node_id, RPDO_OBJECTS),
        PdoLayout.from_od(f"TPDO1_{node_id}", od, L.TPDO1_BASE + node_id, TPDO_OBJECTS),
    )


@functools.lru_cache(maxsize=16)
def _period_frames(path: str) -> tuple[int, int, int]:
    rpdo, tpdo = configured_layouts(load_eds(path, 1), 1)
    return 0, rpdo.n_bytes, tpdo.n_bytes


def eds_per_node(eds: EdsSpec, n: int) -> list[EdsPath]:
    """The EDS of each of ``n`` nodes: one for all, or one per node.

    Raises:
        ConfigError: a list of EDS files that is not one per node.
    """
    paths = list(eds) if isinstance(eds, (list, tuple)) else [eds] * n
    if len(paths) != n:
        raise ConfigError(f"give one EDS for every node ({n}), or one for all; got {len(paths)}")
    return paths  # type: ignore[return-value]  # a str or Path each, else load_eds says which is not


def period_frames(eds: EdsSpec = DRIVE_EDS) -> tuple[int, int, int]:
    """Data bytes of the frames of one period for drives described by ``eds`` (one path, or one per node):
    the SYNC (0), and the largest RPDO1 and TPDO1 as pkpmp maps them."""
    paths: list[EdsPath] = list(eds) if isinstance(eds, (list, tuple)) else [eds]  # type: ignore[list-item]
    sizes = [_period_frames(str(Path(p).resolve())) for p in paths]
    return 0, max(s[1] for s in sizes), max(s[2] for s in sizes)


def _identifier(name: str) -> str:
    word = "".join(c if c.isalnum() else "_" for c in name.title())
    return "_".join(p for p in word.split("_") if p)


def _dbc_message(
    frame_id: int, name: str, dlc: int, sender: str, signals: Sequence[tuple[str, int, int, bool, str]]
) -> list[str]:
    """``signals``: (name, start bit, bits, signed, unit)."""
    out = [f"BO_ {frame_id} {name}: {dlc} {sender}"]
    for sname, start, bits, signed, unit in signals:
        lo = -(2 ** (bits - 1)) if signed else 0
        hi = 2 ** (bits - 1) - 1 if signed else 2**bits - 1
        sign = "-" if signed else "+"
        out.append(f' SG_ {sname} : {start}|{bits}@1{sign} (1,0) [{lo}|{hi}] "{unit}" Vector__XXX')
    return out + [""]


def dbc_text(n_nodes: int = 6, eds: EdsSpec = DRIVE_EDS, unit: str = "um") -> str:
    """The drive bus of ``n_nodes`` drives described by ``eds`` as DBC text: RPDO1/TPDO1 as pkpmp maps
    them (signals named after the EDS objects; positions in ``unit``), SYNC, EMCY, heartbeat, NMT."""
    if not 1 <= n_nodes <= L.MAX_NODES:
        raise ConfigError(f"n_nodes must be in [1, {L.MAX_NODES}], got {n_nodes}")
    lines = ['VERSION ""', "", "NS_ :", "", "BS_:", ""]
    lines += ["BU_: HOST " + " ".join(f"DRIVE{n}" for n in range(1, n_nodes + 1)), ""]
    lines += _dbc_message(L.NMT_ID, "NMT", 2, "HOST", [("NmtCommand", 0, 8, False, ""), ("NmtNode", 8, 8, False, "")])
    lines += _dbc_message(L.SYNC_ID, "SYNC", 0, "HOST", [])
    for n in range(1, n_nodes + 1):
        od = load_eds(eds_per_node(eds, n_nodes)[n - 1], n)
        for pdo, sender in zip(configured_layouts(od, n), ("HOST", f"DRIVE{n}")):
            signals = [
                (f"{_identifier(o.name)}_{n}", o.offset, o.bits, o.signed, unit if o.index in (0x607A, 0x6064) else "")
                for o in pdo.objects
            ]
            lines += _dbc_message(pdo.cob_id, pdo.name, pdo.n_bytes, sender, signals)
        lines += _dbc_message(
            L.EMCY_BASE + n,
            f"EMCY_{n}",
            8,
            f"DRIVE{n}",
            [(f"EmcyCode_{n}", 0, 16, False, ""), (f"EmcyRegister_{n}", 16, 8, False, "")],
        )
        lines += _dbc_message(
            L.HEARTBEAT_BASE + n, f"HEARTBEAT_{n}", 1, f"DRIVE{n}", [(f"NmtState_{n}", 0, 8, False, "")]
        )
    return "\n".join(lines) + "\n"

"""How much of a CAN bus one streaming period takes: frame sizes with worst-case bit stuffing.

**Classical CAN.** A data frame with an 11-bit identifier and ``n`` data bytes has ``47 + 8 n`` bits: start
of frame 1, identifier 11, RTR 1, IDE 1, r0 1, DLC 4, data ``8 n``, CRC 15, CRC delimiter 1, ACK 2, end of
frame 7, intermission 3. The transmitter inserts a stuff bit after five equal bits in the stuffed part (start
of frame through CRC, ``34 + 8 n`` bits), at worst ``floor((34 + 8 n - 1) / 4)`` of them. A 29-bit
identifier adds 20 bits (SRR, IDE, 18 identifier bits), all in the stuffed part (8 data bytes: 135 bits
standard, 160 extended, at worst).

**CAN FD** (ISO 11898-1:2015, 11-bit identifier), for planning: the arbitration phase at the nominal bit
rate -- start of frame 1, identifier 11, RRS 1, IDE 1, FDF 1, res 1, BRS 1 (17 bits) -- then at the data bit
rate ESI 1, DLC 4, data ``8 n`` (``n`` one of 0..8, 12, 16, 20, 24, 32, 48, 64), stuff count 4, CRC 17
(``n`` <= 16) or 21, a fixed stuff bit before the stuff count and after every four bits of stuff count and
CRC (6 or 7), CRC delimiter 1; then at the nominal rate ACK 2, end of frame 7, intermission 3. Dynamic
stuffing covers start of frame through the data field (at worst ``floor((22 + 8 n - 1) / 4)`` bits, of which
at most 4 fall in the arbitration phase). pkpmp's drives speak classical CANopen (python-canopen has no
CANopen FD); the FD figures say what the same period would take on an FD bus.

One period of the CANopen drive bus (:mod:`pkpmp.bus.dictionary`) carries a SYNC (no data) and, per
axis, an RPDO1 (controlword + target position, 6 bytes) and a TPDO1 (statusword + position actual, 6
bytes); heartbeats (1 byte per node per heartbeat period) add a little. At 1 kHz x 6 axes that is 1187
bits without stuffing and 1435 at worst: 119-144 % of a 1 Mbit/s bus, a rate the in-process virtual bus
carries but no real one can. (The earlier custom layout, SYNC 1 + set-point 7 + reply 8 bytes, needed
134-162 %.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pkpmp.bus.dictionary import period_frames
from pkpmp.errors import ConfigError

__all__ = [
    "FD_SIZES",
    "LOAD_LIMIT",
    "BusLoad",
    "bus_load",
    "check_bus_load",
    "fd_frame_bits",
    "frame_bits",
    "highest_rate",
]

#: the largest fraction of the bus one streaming period may take (the rest: retransmissions, other traffic)
LOAD_LIMIT = 0.8
#: data bytes of a heartbeat frame
_HEARTBEAT = 1
#: the data field sizes a CAN FD frame can have (a payload in between is padded to the next)
FD_SIZES = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)


def frame_bits(n_bytes: int, worst_case: bool = True, extended: bool = False) -> int:
    """Bits on the wire of one classical CAN data frame of ``n_bytes`` (0..8), stuffing at worst or none."""
    if not 0 <= int(n_bytes) <= 8:
        raise ConfigError(f"a classical CAN frame carries 0..8 data bytes, not {n_bytes}")
    stuffed = 34 + 8 * int(n_bytes) + (20 if extended else 0)
    total = 47 + 8 * int(n_bytes) + (20 if extended else 0)
    return total + (math.floor((stuffed - 1) / 4) if worst_case else 0)


def fd_frame_bits(n_bytes: int, worst_case: bool = True) -> tuple[int, int]:
    """Bits of one CAN FD data frame (11-bit identifier) carrying ``n_bytes`` (0..64, padded to the next
    size of :data:`FD_SIZES`): ``(bits at the nominal rate, bits at the data rate)``."""
    if not 0 <= int(n_bytes) <= 64:
        raise ConfigError(f"a CAN FD frame carries 0..64 data bytes, not {n_bytes}")
    n = next(size for size in FD_SIZES if size >= int(n_bytes))
    crc = 17 if n <= 16 else 21
    arbitration, control_and_data = 17, 5 + 8 * n
    stuff = math.floor((arbitration + control_and_data - 1) / 4) if worst_case else 0
    stuff_arbitration = min(stuff, math.floor((arbitration - 1) / 4))
    fixed_stuff = math.ceil((4 + crc) / 4)
    nominal = arbitration + stuff_arbitration + 2 + 7 + 3
    data = control_and_data + (stuff - stuff_arbitration) + 4 + crc + fixed_stuff + 1
    return nominal, data


@dataclass(frozen=True)
class BusLoad:
    """Bus time of one period (no stuffing, worst case) and the fraction of the bus it takes.

    ``data_bitrate`` is ``None`` on a classical CAN bus, the data-phase bit rate of a CAN FD bus otherwise.
    """

    rate_hz: float
    axes: int
    bitrate: float
    seconds_min: float
    seconds_worst: float
    data_bitrate: float | None = None

    @property
    def load_min(self) -> float:
        return self.seconds_min * self.rate_hz

    @property
    def load_worst(self) -> float:
        return self.seconds_worst * self.rate_hz

    @property
    def bus(self) -> str:
        if self.data_bitrate is None:
            return f"{self.bitrate / 1e6:g} Mbit/s CAN bus"
        return f"{self.bitrate / 1e6:g}/{self.data_bitrate / 1e6:g} Mbit/s CAN FD bus"


def _frame_seconds(n_bytes: int, worst: bool, bitrate: float, data_bitrate: float | None) -> float:
    if data_bitrate is None:
        return frame_bits(n_bytes, worst) / bitrate
    nominal, data = fd_frame_bits(n_bytes, worst)
    return nominal / bitrate + data / data_bitrate


def _period_seconds(
    axes: int, worst: bool, frames: tuple[int, int, int], bitrate: float, data_bitrate: float | None
) -> float:
    """Bus time of the frames sent once a period: the SYNC, then per axis an RPDO and a TPDO."""
    sync, rpdo, tpdo = frames
    t = lambda n: _frame_seconds(n, worst, bitrate, data_bitrate)  # noqa: E731
    return t(sync) + axes * (t(rpdo) + t(tpdo))


def _check_rates(
    axes: int, bitrate: float, data_bitrate: float | None, heartbeat_period: float, rate_hz: float = 1.0
) -> None:
    if not (rate_hz > 0 and bitrate > 0 and heartbeat_period > 0 and int(axes) >= 1):
        raise ConfigError(f"bus load of {axes} axes at {rate_hz} Hz on {bitrate} bit/s: all must be positive")
    if data_bitrate is not None and not data_bitrate >= bitrate:
        raise ConfigError(f"a CAN FD data bit rate ({data_bitrate} bit/s) is at least the nominal one ({bitrate})")


def bus_load(
    axes: int,
    rate_hz: float,
    bitrate: float = 1e6,
    heartbeat_period: float = 0.1,
    frames: tuple[int, int, int] | None = None,
    data_bitrate: float | None = None,
) -> BusLoad:
    """The load of streaming ``axes`` axes at ``rate_hz`` on a ``bitrate`` bus (classical, or CAN FD with
    ``data_bitrate``), heartbeats every ``heartbeat_period`` seconds from every node averaged over the
    periods; ``frames``: the data bytes of the SYNC, of one RPDO and of one TPDO (default: as pkpmp maps
    the shipped EDS)."""
    _check_rates(axes, bitrate, data_bitrate, heartbeat_period, rate_hz)
    frames = frames or period_frames()
    heartbeats = axes / (heartbeat_period * rate_hz)  # heartbeat frames per period

    def seconds(worst: bool) -> float:
        return _period_seconds(axes, worst, frames, bitrate, data_bitrate) + heartbeats * _frame_seconds(
            _HEARTBEAT, worst, bitrate, data_bitrate
        )

    return BusLoad(float(rate_hz), int(axes), float(bitrate), seconds(False), seconds(True), data_bitrate)


def highest_rate(
    axes: int,
    bitrate: float = 1e6,
    limit: float = LOAD_LIMIT,
    heartbeat_period: float = 0.1,
    frames: tuple[int, int, int] | None = None,
    data_bitrate: float | None = None,
) -> float:
    """The highest streaming rate [Hz] whose worst-case load stays within ``limit``: the bus time left by the
    heartbeats, divided by one period's frames."""
    _check_rates(axes, bitrate, data_bitrate, heartbeat_period)
    frames = frames or period_frames()
    heartbeat_share = axes * _frame_seconds(_HEARTBEAT, True, bitrate, data_bitrate) / heartbeat_period
    return max((limit - heartbeat_share) / _period_seconds(axes, True, frames, bitrate, data_bitrate), 0.0)


def check_bus_load(
    axes: int,
    rate_hz: float,
    bitrate: float = 1e6,
    limit: float = LOAD_LIMIT,
    frames: tuple[int, int, int] | None = None,
    data_bitrate: float | None = None,
) -> BusLoad:
    """The load, or a :class:`~pkpmp.errors.ConfigError` saying the highest rate that fits.

    Raises:
        ConfigError: the worst-case load exceeds ``limit`` of the bus.
    """
    load = bus_load(axes, rate_hz, bitrate, frames=frames, data_bitrate=data_bitrate)
    if load.load_worst > limit:
        best = highest_rate(axes, bitrate, limit, frames=frames, data_bitrate=data_bitrate)
        raise ConfigError(
            f"{axes} axes at {rate_hz:g} Hz need {load.load_min * 100:.0f}-{load.load_worst * 100:.0f} % of a "
            f"{load.bus} (worst-case bit stuffing); the limit is {limit * 100:.0f} %: the highest rate that fits "
            f"is {best:.0f} Hz"
        )
    return load

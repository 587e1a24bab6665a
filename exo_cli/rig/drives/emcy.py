"""CiA 301 emergency (EMCY) frames and CiA 402 statusword states, decoded into words for a stop's reason.

An EMCY frame (COB-ID 0x80 + node id) is 8 bytes: the error code (uint16, little-endian), the
error register (1001h, uint8), five bytes the manufacturer's. The code's class (its high byte or
nibble) comes from ``canopen``'s own table (:class:`canopen.emcy.EmcyError`, CiA 301 Table 21);
the finer codes below are CiA 301's and CiA 402's (CiA 402-2, "Error code", 603Fh) that drives
commonly send. Pure functions, no I/O.
"""

from __future__ import annotations

import struct

#: CiA 301 Table 21 and CiA 402-2 error codes, finer than canopen's classes
CODES = {
    0x2110: "short circuit / earth leakage (input side)",
    0x2220: "continuous over-current inside the device",
    0x2250: "short circuit (device internal)",
    0x2310: "continuous over-current (motor side)",
    0x2320: "short circuit / earth leakage (motor side)",
    0x3110: "mains over-voltage",
    0x3120: "mains under-voltage",
    0x3210: "DC link over-voltage",
    0x3220: "DC link under-voltage",
    0x4210: "excess temperature device",
    0x4310: "excess temperature drive",
    0x4410: "excess temperature supply",
    0x5113: "supply voltage (logic) too low",
    0x5530: "data storage (non-volatile memory)",
    0x6100: "internal software",
    0x6320: "parameter error",
    0x7121: "motor blocked",
    0x7300: "sensor",
    0x7305: "incremental sensor 1 fault",
    0x8110: "CAN overrun (objects lost)",
    0x8120: "CAN in error passive mode",
    0x8130: "life guard or heartbeat error",
    0x8140: "recovered from bus off",
    0x8150: "CAN-ID collision",
    0x8210: "PDO not processed due to length error",
    0x8220: "PDO length exceeded",
    0x8250: "RPDO timeout",
    0x8400: "velocity speed controller (deviation)",
    0x8611: "following error",
    0x9000: "external error",
}
#: CiA 301 1001h error register bits
REGISTER_BITS = (
    "generic",
    "current",
    "voltage",
    "temperature",
    "communication",
    "device profile specific",
    "reserved",
    "manufacturer specific",
)
_EMCY = struct.Struct("<HB5s")


def decode_emcy(data: bytes | bytearray) -> tuple[int, int, bytes]:
    """(error code, error register, manufacturer bytes) of an EMCY frame; ValueError if short."""
    if len(data) < 3:
        raise ValueError(f"an EMCY frame has 8 bytes, not {len(data)}")
    code, register, extra = _EMCY.unpack(bytes(data[:8]).ljust(8, b"\0"))
    return code, register, extra


def describe_emcy(code: int, register: int, extra: bytes = b"") -> str:
    """One phrase: ``EMCY 0x2310 (Current: continuous over-current (motor side)), error register
    0x03 (generic, current)``."""
    from canopen.emcy import EmcyError

    klass = EmcyError(code, register, extra, 0.0).get_desc()
    fine = CODES.get(code)
    what = f"{klass}: {fine}" if klass and fine else (fine or klass or "unknown code")
    bits = [name for i, name in enumerate(REGISTER_BITS) if register & (1 << i)]
    reg = f", error register 0x{register:02X} ({', '.join(bits)})" if bits else ""
    vendor = f", manufacturer bytes {extra.hex()}" if extra and any(extra) else ""
    return f"EMCY 0x{code:04X} ({what}){reg}{vendor}"


# --- CiA 402 state machine (CiA 402-2, 6041h statusword) ------------------------------------
NOT_READY = "not ready to switch on"
SWITCH_ON_DISABLED = "switch on disabled"
READY = "ready to switch on"
SWITCHED_ON = "switched on"
OPERATION_ENABLED = "operation enabled"
QUICK_STOP_ACTIVE = "quick stop active"
FAULT_REACTION = "fault reaction active"
FAULT = "fault"

#: controlword commands (CiA 402-2, 6040h)
CW_SHUTDOWN = 0x0006
CW_SWITCH_ON = 0x0007  # also "disable operation" from operation enabled
CW_ENABLE = 0x000F
CW_DISABLE_VOLTAGE = 0x0000
CW_QUICK_STOP = 0x0002
CW_FAULT_RESET = 0x0080
SW_FAULT = 0x0008  #: statusword bit 3


def state_of(statusword: int) -> str:
    """The CiA 402 state a statusword shows."""
    s = statusword
    if s & 0x4F == 0x00:
        return NOT_READY
    if s & 0x4F == 0x40:
        return SWITCH_ON_DISABLED
    if s & 0x6F == 0x21:
        return READY
    if s & 0x6F == 0x23:
        return SWITCHED_ON
    if s & 0x6F == 0x27:
        return OPERATION_ENABLED
    if s & 0x6F == 0x07:
        return QUICK_STOP_ACTIVE
    if s & 0x4F == 0x0F:
        return FAULT_REACTION
    if s & 0x4F == 0x08:
        return FAULT
    return f"unknown (statusword 0x{s:04X})"


STATUSWORD = {  # the bits a drive in each state shows (bits 0-6; bit 4 voltage enabled set where powered)
    NOT_READY: 0x0000,
    SWITCH_ON_DISABLED: 0x0040,
    READY: 0x0021,
    SWITCHED_ON: 0x0023,
    OPERATION_ENABLED: 0x0027,
    QUICK_STOP_ACTIVE: 0x0007,
    FAULT_REACTION: 0x000F,
    FAULT: 0x0008,
}

"""What a CAN error frame says, and whether the bridge must stop for it (no ROS).

SocketCAN reports the controller's and the bus's trouble as error frames: the error classes are
bits of the frame's identifier, the details in its data (Linux ``include/uapi/linux/can/error.h``;
python-can passes both on, ``is_error_frame`` set). Not every error frame is a failure. CAN's own
fault confinement (ISO 11898-1) retransmits a frame that a bit or stuff error destroyed and keeps a
transmit and a receive error counter per controller: one error frame on a bus with motors' PWM
beside it is a disturbance that the bus has already mended, and a stack that latched an emergency
stop on each would stop a vehicle for nothing. The counters judge the rate for us, so:

- **stop** (a latched quick stop of every drive): bus-off; the controller error passive (a counter
  over 127: it may no longer flag errors, frames can be lost unseen) or its buffers overflowing
  (frames lost); no acknowledgement of a frame (nobody else on the bus, or the bus open); a
  transmit timeout; a transceiver fault (a CAN_H or CAN_L wire open or shorted); a controller
  restarted (it was bus-off); a class this module does not know.
- **disturbed** (counted, said, no stop): a protocol violation or bus error the controller
  recovered from, a lost arbitration, the warning level (a counter over 95), back to error active,
  a report of the counters.

What a disturbed bus costs shows where it matters: a drive's answer that did not come in its
sample is counted missing and, after 2 samples, the joint states are withheld; a heartbeat missed
for 3 periods latches a stop (agv_hw_bridge.bridge).
"""

from __future__ import annotations

from dataclasses import dataclass

# Error classes: bits of the error frame's identifier.
CAN_ERR_TX_TIMEOUT = 0x001
CAN_ERR_LOSTARB = 0x002
CAN_ERR_CRTL = 0x004
CAN_ERR_PROT = 0x008
CAN_ERR_TRX = 0x010
CAN_ERR_ACK = 0x020
CAN_ERR_BUSOFF = 0x040
CAN_ERR_BUSERROR = 0x080
CAN_ERR_RESTARTED = 0x100
CAN_ERR_CNT = 0x200
KNOWN_CLASSES = 0x3FF

# data[1] of CAN_ERR_CRTL: the controller's state.
CRTL_RX_OVERFLOW = 0x01
CRTL_TX_OVERFLOW = 0x02
CRTL_RX_WARNING = 0x04
CRTL_TX_WARNING = 0x08
CRTL_RX_PASSIVE = 0x10
CRTL_TX_PASSIVE = 0x20
CRTL_ACTIVE = 0x40

# data[2] of CAN_ERR_PROT: the kind of protocol violation.
PROT_KINDS = ((0x01, "single bit error"), (0x02, "frame format error"), (0x04, "bit stuffing error"),
              (0x08, "dominant bit not sent"), (0x10, "recessive bit not sent"), (0x20, "bus overload"),
              (0x40, "active error announcement"), (0x80, "transmission error"))

_STOP_CRTL = ((CRTL_RX_OVERFLOW, "receive buffer overflow (frames lost)"),
              (CRTL_TX_OVERFLOW, "transmit buffer overflow (frames lost)"),
              (CRTL_RX_PASSIVE, "controller error passive (receive errors over 127)"),
              (CRTL_TX_PASSIVE, "controller error passive (transmit errors over 127)"))
_DISTURBED_CRTL = ((CRTL_RX_WARNING, "controller at the error warning level (receive errors over 95)"),
                   (CRTL_TX_WARNING, "controller at the error warning level (transmit errors over 95)"),
                   (CRTL_ACTIVE, "controller back to error active"))
_STOP_CLASSES = ((CAN_ERR_BUSOFF, "bus-off"),
                 (CAN_ERR_TX_TIMEOUT, "transmit timeout"),
                 (CAN_ERR_ACK, "no acknowledgement (no other node on the bus, or the bus open)"),
                 (CAN_ERR_TRX, "transceiver fault (a CAN_H or CAN_L wire)"),
                 (CAN_ERR_RESTARTED, "controller restarted (it was bus-off)"))
_DISTURBED_CLASSES = ((CAN_ERR_LOSTARB, "arbitration lost"), (CAN_ERR_BUSERROR, "bus error"))


@dataclass(frozen=True)
class ErrorFrame:
    stop: bool          # the bus failed: every drive to quick stop, latched
    what: str           # what the frame says, for the log and the latch's cause


def classify(can_id: int, data: bytes = b"") -> ErrorFrame:
    """What the error frame with identifier ``can_id`` (its error classes) and ``data`` says."""
    data = bytes(data) + bytes(max(0, 8 - len(data)))
    classes = can_id & 0x1FFFFFFF
    stop, disturbed = [], []
    for bit, what in _STOP_CLASSES:
        if classes & bit:
            stop.append(what)
    if classes & CAN_ERR_CRTL:
        state = data[1]
        stop += [what for bit, what in _STOP_CRTL if state & bit]
        disturbed += [what for bit, what in _DISTURBED_CRTL if state & bit]
        if not state:
            disturbed.append("controller problem (unspecified)")
    if classes & CAN_ERR_PROT:
        kinds = [what for bit, what in PROT_KINDS if data[2] & bit] or ["unspecified"]
        disturbed.append(f"protocol violation ({', '.join(kinds)}; location 0x{data[3]:02X})")
    disturbed += [what for bit, what in _DISTURBED_CLASSES if classes & bit]
    if classes & CAN_ERR_CNT:
        disturbed.append(f"error counters: transmit {data[6]}, receive {data[7]}")
    unknown = classes & ~KNOWN_CLASSES
    if unknown or not classes:
        stop.append(f"error frame of unknown class 0x{classes:08X}")
    if stop:
        return ErrorFrame(True, "; ".join(stop + disturbed))
    return ErrorFrame(False, "; ".join(disturbed))

"""The error frames of Linux SocketCAN (include/uapi/linux/can/error.h), as a controller sends them:
the ones of a failed bus stop the vehicle, the ones of an error the bus recovered from do not."""

import pytest

from agv_hw_bridge.can_errors import classify

CAN_ERR_FLAG = 0x20000000          # set in the kernel's can_id of an error frame (python-can keeps it out)


def frame(data1=0, data2=0, data3=0, tx=0, rx=0):
    return bytes([0, data1, data2, data3, 0, 0, tx, rx])


@pytest.mark.parametrize("can_id, data, says", [
    (0x040, frame(), "bus-off"),
    (0x004, frame(data1=0x20), "controller error passive (transmit errors over 127)"),
    (0x004, frame(data1=0x10), "controller error passive (receive errors over 127)"),
    (0x004, frame(data1=0x01), "receive buffer overflow (frames lost)"),
    (0x004, frame(data1=0x02), "transmit buffer overflow (frames lost)"),
    (0x020, frame(), "no acknowledgement"),
    (0x001, frame(), "transmit timeout"),
    (0x010, frame(), "transceiver fault"),
    (0x100, frame(), "controller restarted"),
    (0x400, frame(), "error frame of unknown class 0x00000400"),
    (0x000, frame(), "error frame of unknown class 0x00000000"),
])
def test_the_frames_of_a_failed_bus_stop(can_id, data, says):
    verdict = classify(can_id, data)
    assert verdict.stop and says in verdict.what


@pytest.mark.parametrize("can_id, data, says", [
    (0x088, frame(data2=0x01, data3=0x0A), "protocol violation (single bit error; location 0x0A)"),
    (0x008, frame(data2=0x04), "protocol violation (bit stuffing error; location 0x00)"),
    (0x008, frame(data2=0x12), "protocol violation (frame format error, recessive bit not sent"),
    (0x008, frame(), "protocol violation (unspecified"),
    (0x002, frame(), "arbitration lost"),
    (0x080, frame(), "bus error"),
    (0x004, frame(data1=0x08), "controller at the error warning level (transmit errors over 95)"),
    (0x004, frame(data1=0x04), "controller at the error warning level (receive errors over 95)"),
    (0x004, frame(data1=0x40), "controller back to error active"),
    (0x004, frame(), "controller problem (unspecified)"),
    (0x200, frame(tx=97, rx=3), "error counters: transmit 97, receive 3"),
])
def test_the_frames_of_an_error_the_bus_recovered_from_do_not(can_id, data, says):
    verdict = classify(can_id, data)
    assert not verdict.stop and says in verdict.what


def test_a_frame_that_says_both_stops_and_says_both():
    """A controller reports the warning level and error passive in one frame as its counter climbs;
    bus-off with the counters beside it: the worst decides, the rest is said too."""
    verdict = classify(0x004, frame(data1=0x08 | 0x20))
    assert verdict.stop and "error passive" in verdict.what and "warning level" in verdict.what
    verdict = classify(0x040 | 0x200, frame(tx=255, rx=0))
    assert verdict.stop and verdict.what == "bus-off; error counters: transmit 255, receive 0"


def test_the_kernels_error_flag_and_a_short_frame_are_taken_as_they_come():
    assert classify(CAN_ERR_FLAG | 0x040).what == "bus-off"            # the flag is no error class
    assert classify(0x004, b"\x00\x20").stop                           # data shorter than 8 bytes

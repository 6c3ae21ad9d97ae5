"""Tests of leafprobe.testing (fake_serial)."""

from __future__ import annotations

import pytest
import serial

from leafprobe.testing import fake_serial


def test_fake_serial_answers_writes_through_on_write():
    writes = []

    def on_write(data: bytes) -> bytes | None:
        writes.append(data)
        return b"ok\r\n" if data.endswith(b"\n") else None

    ser = fake_serial(on_write=on_write, read_timeout=0.0)
    assert ser.write(b"G4 P0\n") == 6
    assert ser.write(b"?") == 1
    assert writes == [b"G4 P0\n", b"?"]
    assert ser.in_waiting == 4
    assert ser.readline() == b"ok\r\n"
    assert ser.in_waiting == 0
    assert ser.read(1) == b""  # nothing buffered: times out empty
    assert [c.args[0] for c in ser.write.call_args_list] == [b"G4 P0\n", b"?"]


def test_fake_serial_incoming_and_partial_reads():
    ser = fake_serial(incoming=b"Grbl 1.1h\r\nok\r\n", read_timeout=0.0)
    assert ser.read(4) == b"Grbl"
    assert ser.read_until(b"\n") == b" 1.1h\r\n"
    ser.reset_input_buffer()
    assert ser.in_waiting == 0
    assert ser.port == "FAKE"


def test_fake_serial_unconfigured_methods_raise_naming_the_method():
    ser = fake_serial()
    with pytest.raises(NotImplementedError, match=r"Serial\.send_break\(\) is not configured"):
        ser.send_break()
    with pytest.raises(NotImplementedError, match=r"Serial\.cancel_read\(\)"):
        ser.cancel_read()


def test_fake_serial_is_spec_set():
    ser = fake_serial()
    with pytest.raises(AttributeError):
        ser.not_a_serial_attribute = 1
    ser.timeout = 0.5  # a real attribute may be set
    assert ser.timeout == 0.5


def test_fake_serial_closed_port_refuses_io():
    ser = fake_serial()
    ser.close()
    assert not ser.is_open
    with pytest.raises(serial.PortNotOpenError):
        ser.write(b"x")
    with pytest.raises(serial.PortNotOpenError):
        ser.read(1)

"""Robotiq socket protocol: the client against the fake gripper over a real TCP socket."""

from __future__ import annotations

import socket

import pytest

from eyerl.hardware.fake_robotiq import FakeGripperConfig, FakeRobotiqServer
from eyerl.hardware.robotiq import RobotiqError, RobotiqGripper

pytestmark = pytest.mark.timeout(60)


def test_position_round_trip_over_a_socket() -> None:
    with FakeRobotiqServer() as server, RobotiqGripper(*server.address, timeout=0.5) as gripper:
        assert server.address[0] == "127.0.0.1" and server.address[1] != 63352
        assert gripper.get("STA") == 0
        gripper.activate(timeout=2.0)
        assert gripper.get("STA") == 3
        gripper.move(128, speed=255, force=100)
        assert gripper.wait_until_stopped(timeout=2.0) == 3  # at the requested position
        assert gripper.position() == 128
        assert gripper.get("PRE") == 128
        assert gripper.get("FOR") == 100
        gripper.move_fraction(0.25)
        gripper.wait_until_stopped(timeout=2.0)
        assert gripper.position() == 64
        assert "SET POS 128 SPE 255 FOR 100 GTO 1" in server.lines


def test_raw_protocol_lines() -> None:
    with FakeRobotiqServer() as server, socket.create_connection(server.address, timeout=1.0) as s:
        s.sendall(b"SET POS 128\n")
        assert s.recv(64) == b"ack\n"
        s.sendall(b"GET PRE\n")
        assert s.recv(64) == b"PRE 128\n"
        s.sendall(b"GET NOPE\n")
        assert s.recv(64) == b"?\n"


def test_closing_on_an_object_stops_there() -> None:
    config = FakeGripperConfig(object_position=100)
    with FakeRobotiqServer(config) as server, RobotiqGripper(*server.address) as gripper:
        gripper.activate()
        gripper.move(255)
        assert gripper.wait_until_stopped(timeout=2.0) == 2  # object found while closing
        assert gripper.position() == 100


def test_bad_values_are_refused_before_sending() -> None:
    with FakeRobotiqServer() as server, RobotiqGripper(*server.address) as gripper:
        with pytest.raises(ValueError, match="POS"):
            gripper.move(300)
        with pytest.raises(ValueError, match="read-only"):
            gripper.set(STA=3)
        assert server.lines == []
        with pytest.raises(RobotiqError, match="expected 'XYZ <int>'"):
            gripper.get("XYZ")


def test_silent_server_times_out() -> None:
    with socket.create_server(("127.0.0.1", 0)) as silent:
        gripper = RobotiqGripper(*silent.getsockname()[:2], timeout=0.1).connect()
        try:
            with pytest.raises(RobotiqError, match="no reply"):
                gripper.get("POS")
        finally:
            gripper.close()

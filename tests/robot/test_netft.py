"""The ATI Net F/T client against a loopback RDT box with scripted force profiles."""

from __future__ import annotations

import socket
import time

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from core.config import NetFTConfig
from robot.base import DeviceError, ForceTorqueSensor, NotConnectedError, Wrench
from robot.real.netft import CMD_START_STREAMING, CMD_STOP, NetFTSensor, WristRotation, parse_record, request
from robot.skills import force_guard
from tests.robot.fake_rdt import FakeNetFT

RATE = 500.0


def _config(port: int, **kw) -> NetFTConfig:
    kw.setdefault("http_port", 0)  # the fake box has no web server unless a test gives it one
    return NetFTConfig(host="127.0.0.1", port=port, rate=RATE, timeout=kw.pop("timeout", 0.5), **kw)


def _steady(force=(0.0, 0.0, 0.0), torque=(0.0, 0.0, 0.0)):
    return lambda i: (np.asarray(force, float), np.asarray(torque, float))


def test_rdt_messages_round_trip():
    assert request(CMD_START_STREAMING) == bytes([0x12, 0x34, 0x00, 0x02, 0, 0, 0, 0])
    record = bytes.fromhex("000000070000000900000000") + np.array([1, -2, 3, -4, 5, -6], ">i4").tobytes()
    rdt, ft, status, counts = parse_record(record)
    assert (rdt, ft, status) == (7, 9, 0) and counts.tolist() == [1, -2, 3, -4, 5, -6]
    with pytest.raises(ValueError, match="RDT record must be 36 bytes, got 35"):
        parse_record(record[:-1])


def test_stream_in_newtons_and_bias_removes_the_resting_load():
    box = FakeNetFT(_steady((0.5, -1.0, -7.25), (0.01, 0.0, -0.02)), rate=RATE, counts_per_unit=1e6)
    sensor = NetFTSensor(_config(box.port))
    try:
        with pytest.raises(NotConnectedError, match="is not connected"):
            sensor.read()
        sensor.connect()
        assert isinstance(sensor, ForceTorqueSensor)
        w = sensor.read()
        assert np.allclose(w.force, [0.5, -1.0, -7.25]) and np.allclose(w.torque, [0.01, 0.0, -0.02])
        t0 = time.monotonic()
        batch = sensor.samples(50)
        # it waits for 50 new samples (a lower bound: a loaded machine only makes it later)
        assert len(batch) == 50 and time.monotonic() - t0 >= 49 / RATE
        sensor.bias()
        assert np.allclose(sensor.read().force, 0.0, atol=1e-9)
        assert sensor.lost_packets == 0 and sensor.status == 0
    finally:
        sensor.disconnect()
        box.close()
    assert box.commands[0] == CMD_START_STREAMING and box.commands[-1] == CMD_STOP


def test_a_force_step_trips_the_descent_guard():
    # 6 N of resting load, then contact adds 4 N along z from sample 150 on
    box = FakeNetFT(lambda i: (np.array([0.0, 0.0, -6.0 + (4.0 if i >= 150 else 0.0)]), np.zeros(3)), rate=RATE)
    sensor = NetFTSensor(_config(box.port))
    try:
        sensor.connect()
        reference = sensor.read()
        guard = force_guard(sensor, reference, 3.0, (2,))
        polls = 0
        while not guard():
            polls += 1
            sensor.samples(1)
            assert polls < 400, "the guard never tripped"
        assert sensor.read().force[2] == pytest.approx(-2.0)
    finally:
        sensor.disconnect()
        box.close()


def test_lost_packets_are_counted_and_a_status_word_stops_the_reading_while_it_stands():
    # a non-zero status was only kept: a saturated transducer's counts went on feeding the guards
    box = FakeNetFT(
        _steady((0, 0, 1)), rate=RATE, drop=lambda i: i % 10 == 5, status=lambda i: 0x8001 if 30 <= i < 40 else 0
    )
    sensor = NetFTSensor(_config(box.port))
    try:
        sensor.connect()
        with pytest.raises(DeviceError, match=r"ATI Net F/T at 127\.0\.0\.1:\d+ reports status 0x00008001: the box"):
            sensor.samples(60)
        sensor.samples(30)  # the box is healthy again: so is the reading
        assert sensor.status == 0 and np.allclose(sensor.read().force, [0, 0, 1])
        assert 6 <= sensor.lost_packets <= 10
    finally:
        sensor.disconnect()
        box.close()


def test_a_box_that_stops_streaming_is_a_clear_timeout():
    box = FakeNetFT(_steady(), rate=RATE, silent_after=20)
    sensor = NetFTSensor(_config(box.port, timeout=0.3))
    try:
        sensor.connect()
        with pytest.raises(DeviceError, match=r"ATI Net F/T at 127\.0\.0\.1:\d+ stopped streaming: no sample for"):
            sensor.samples(100)
    finally:
        sensor.disconnect()
        box.close()


def test_a_box_that_does_not_answer_fails_to_connect_within_the_timeout():
    quiet = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    quiet.bind(("127.0.0.1", 0))  # a port where nothing answers
    port = quiet.getsockname()[1]
    try:
        sensor = NetFTSensor(_config(port, timeout=0.3))
        t0 = time.monotonic()
        with pytest.raises(DeviceError, match=rf"ATI Net F/T at 127\.0\.0\.1:{port} did not answer within 0\.3 s"):
            sensor.connect()
        assert time.monotonic() - t0 < 1.0
    finally:
        quiet.close()
    # and says what to check (a closed port: refused)
    with pytest.raises(
        DeviceError,
        match=rf"at 127\.0\.0\.1:{port} is unreachable \(Connection refused\): check hardware\.ft\.host and port, that "
        "the box is powered",
    ):
        NetFTSensor(_config(port, timeout=0.3)).connect()
    with pytest.raises(DeviceError, match=r"hardware\.ft\.host is not set"):
        NetFTSensor(NetFTConfig()).connect()


def test_a_box_gone_silent_mid_motion_is_an_error_not_the_last_force():
    box = FakeNetFT(_steady((0.0, 0.0, -6.0)), rate=RATE, silent_after=50)
    sensor = NetFTSensor(_config(box.port, max_age=0.05))
    try:
        sensor.connect()
        assert sensor.read().force[2] == pytest.approx(-6.0)
        time.sleep(0.3)  # the cable is pulled: no sample since
        guard = force_guard(sensor, Wrench(np.zeros(3), np.zeros(3), 0.0), 3.0, (2,))
        with pytest.raises(DeviceError, match=r"stopped streaming: the newest sample is 0\.\d\d s old"):
            guard()
    finally:
        sensor.disconnect()
        box.close()


def test_a_slow_arm_read_does_not_hold_the_stream_back():
    # the receive thread read the arm's pose for every packet (3 ms on an idle franky-sim arm):
    # at 1 kHz the samples queued up, a force step showed 0.7 s late, and each read looked fresh
    box = FakeNetFT(lambda i: (np.array([0.0, 0.0, 10.0 if i >= 400 else 0.0]), np.zeros(3)), rate=1000.0)

    def slow_rotation():
        time.sleep(0.003)
        return np.eye(3)

    config = NetFTConfig(host="127.0.0.1", port=box.port, http_port=0, rate=1000.0)
    sensor = NetFTSensor(config, rotation=slow_rotation)
    try:
        sensor.connect()
        deadline = time.monotonic() + 3.0
        while sensor.read().force[2] < 5.0 and time.monotonic() < deadline:
            pass
        seen = time.monotonic()
        # how far behind the stream the step showed, in the box's samples (a loaded machine sends
        # fewer per second too): 700 before, a handful now
        behind = max(i for i, t in list(box.sent_at.items()) if t <= seen) - 400
        assert 0 <= behind < 50
    finally:
        sensor.disconnect()
        box.close()


def test_zeroed_hanging_the_offset_no_longer_turns_with_the_hand():
    # the transducer's offset is fixed in its own frame: left in, a quarter turn of an empty hand
    # under the carry guard read as 8.5 N, past its 8 N threshold
    offset, mass = np.array([6.0, 0.0, -2.0]), 1.1
    weight = np.array([0.0, 0.0, -mass * 9.81])
    tool_down = np.diag([1.0, -1.0, -1.0])
    pose = {"R": tool_down}  # R_base_sensor: the arm's tool as the station turns it
    box = FakeNetFT(lambda i: (offset + pose["R"].T @ weight, np.zeros(3)), rate=RATE)
    sensor = NetFTSensor(_config(box.port), rotation=lambda: pose["R"])
    turned = Rotation.from_euler("z", 90, degrees=True).as_matrix() @ tool_down
    tilted = Rotation.from_euler("x", 30, degrees=True).as_matrix() @ turned
    try:
        sensor.connect()

        def turn_to(R: np.ndarray) -> np.ndarray:
            """Turn the hand, and the force of a sample the box sent after the turn (a few on:
            one may be in flight), instead of a sleep that assumed one had arrived."""
            pose["R"] = R
            return sensor.samples(3)[-1].force

        reading = {name: turn_to(R) for name, R in (("down", tool_down), ("turned", turned))}
        assert np.linalg.norm(reading["turned"] - reading["down"]) > 8.0  # as it was: the offset turned
        turn_to(tool_down)
        sensor.zero_hanging(mass)
        for R in (tool_down, turned, tilted):
            assert np.allclose(turn_to(R), weight, atol=0.01)  # its weight, in base, and nothing else
        turn_to(tool_down)
        sensor.zero_hanging(None)  # no mass known: exact for turns about the vertical
        assert np.allclose(sensor.samples(1)[0].force, 0.0, atol=0.01)
        assert np.allclose(turn_to(turned), 0.0, atol=0.01)
    finally:
        sensor.disconnect()
        box.close()


WEB = {"cfgcpf": "2000000", "cfgcpt": "500000", "scfgfu": "N", "scfgtu": "Nm", "comrdtrate": "500"}


def test_counts_per_unit_and_rate_come_from_the_box_itself():
    # the config's counts (copied from another box, or left at the default) scaled every force
    box = FakeNetFT(_steady((0, 0, 3), (0.0, 0.2, 0.0)), rate=RATE, counts_per_unit=2_000_000.0, web=WEB)
    box_torque_counts = 500_000.0
    sensor = NetFTSensor(_config(box.port, http_port=box.http_port, counts_per_force=1e6, counts_per_torque=1e6))
    try:
        sensor.connect()
        w = sensor.read()
        assert np.allclose(w.force, [0, 0, 3]) and sensor.counts_per_force == 2e6 and sensor.rate == 500.0
        assert np.allclose(w.torque, [0, 0.2 * 2e6 / box_torque_counts, 0])  # the box's own counts per torque
        assert sensor.settings is not None and sensor.settings.force_unit == "N"
    finally:
        sensor.disconnect()
        box.close()


def test_a_box_set_to_pounds_or_too_slow_is_refused_by_name_and_a_silent_web_server_leaves_the_config():
    box = FakeNetFT(_steady((0, 0, 3)), rate=RATE, web={**WEB, "scfgfu": "lbf", "scfgtu": "lbf-in"})
    with pytest.raises(DeviceError, match=r"reports forces in lbf and torques in lbf-in: set N and Nm"):
        NetFTSensor(_config(box.port, http_port=box.http_port)).connect()
    box.close()
    # a box streaming slower than the config says: max_age passed the config's rate, not the box's
    box = FakeNetFT(_steady((0, 0, 3)), rate=RATE, web={**WEB, "comrdtrate": "5"})
    slow = r"streams at 5 Hz \(its RDT output rate\): hardware.ft.max_age 0.2 s is shorter than two of its samples"
    with pytest.raises(DeviceError, match=slow):
        NetFTSensor(_config(box.port, http_port=box.http_port)).connect()
    box.close()
    box = FakeNetFT(_steady((0, 0, 3)), rate=RATE)  # no web server: the config's counts stand
    closed = socket.socket()
    closed.bind(("127.0.0.1", 0))
    sensor = NetFTSensor(_config(box.port, http_port=closed.getsockname()[1]))
    closed.close()
    try:
        sensor.connect()
        assert sensor.settings is None and np.allclose(sensor.read().force, [0, 0, 3])
    finally:
        sensor.disconnect()
        box.close()


def test_a_box_another_client_stopped_is_asked_to_stream_again():
    # the box serves the last client that asked: `densepack check-hardware` starts and stops it,
    # and the station read "stopped streaming" until the process restarted
    box = FakeNetFT(_steady((0, 0, 2)), rate=RATE)
    sensor = NetFTSensor(_config(box.port, timeout=0.3))
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sensor.connect()
        sensor.ensure_streaming()  # streaming: nothing is sent
        assert box.commands == [CMD_START_STREAMING]
        for command in (CMD_START_STREAMING, CMD_STOP):
            other.sendto(request(command), ("127.0.0.1", box.port))
        time.sleep(0.4)
        with pytest.raises(DeviceError, match="stopped streaming"):
            sensor.read()
        sensor.ensure_streaming()
        assert box.commands[-1] == CMD_START_STREAMING and np.allclose(sensor.read().force, [0, 0, 2])
        box.silent_after = 0  # a box that does not come back
        time.sleep(0.4)
        with pytest.raises(DeviceError, match=r"stopped streaming: no sample for 0\.3 s"):
            sensor.ensure_streaming()
    finally:
        other.close()
        sensor.disconnect()
        box.close()


def test_the_wrist_rotation_turns_samples_into_base():
    T_flange_tcp = np.eye(4)
    T_flange_tcp[:3, :3] = Rotation.from_euler("z", -45, degrees=True).as_matrix()

    class DownArm:  # the tool pointing straight down
        name = "arm"

        def tcp_pose(self):
            T = np.eye(4)
            T[:3, :3] = Rotation.from_euler("x", 180, degrees=True).as_matrix()
            return T

    # the adapter turns the sensor 45 degrees about the flange's z: its x is the tcp's y
    rotation = WristRotation(DownArm(), T_flange_tcp, (0.0, 0.0, np.pi / 4))
    # the sensor's z points down: the hand's 10.8 N weight pushes along +z, and a 2 N pull
    # along the sensor's x is one along -y in base
    box = FakeNetFT(_steady((2.0, 0.0, 10.8)), rate=RATE)
    sensor = NetFTSensor(_config(box.port), rotation=rotation)
    try:
        sensor.connect()
        assert np.allclose(sensor.read().force, [0.0, -2.0, -10.8], atol=1e-5)
    finally:
        sensor.disconnect()
        box.close()


def test_check_hardware_says_where_the_counts_per_unit_came_from():
    from robot.real.check import ft_probe

    for web, said in ((WEB, "2000000 counts/N and 500 Hz from the box"), (None, "its web server did not answer")):
        box = FakeNetFT(_steady((0, 0, 3)), rate=RATE, counts_per_unit=2e6 if web else 1e6, web=web)
        sensor = NetFTSensor(_config(box.port, http_port=box.http_port or 0))
        try:
            sensor.connect()
            assert ft_probe(sensor) == f"force [0.0, 0.0, 3.0] N; {said}" + (
                "" if web else ": the config's counts per unit and rate"
            )
        finally:
            sensor.disconnect()
            box.close()

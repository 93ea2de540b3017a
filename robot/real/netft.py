"""ATI Net F/T over UDP RDT: a small client for the box's raw data transfer protocol.

The box answers a 8-byte request (header 0x1234, command, sample count; big-endian) with
36-byte records: RDT sequence, F/T sequence, status word, then Fx Fy Fz Tx Ty Tz as signed
counts. Counts become newtons and newton-metres through the counts-per-force/torque of the
box's active configuration, read from its web server on connect (netftapi2.xml; the config's
values where it does not answer). A background thread receives the stream; gaps in
the RDT sequence are counted as lost packets; a box that does not answer within the timeout is
a DeviceError naming its address.
"""

from __future__ import annotations

import contextlib
import socket
import struct
import threading
import time
import urllib.request
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from xml.etree import ElementTree

import numpy as np
from scipy.spatial.transform import Rotation

from core.config import NetFTConfig
from robot.base import Arm, Device, DeviceError, Wrench, requires_connection

HEADER = 0x1234
CMD_STOP = 0x0000
CMD_START_STREAMING = 0x0002
CMD_SET_SOFTWARE_BIAS = 0x0042
REQUEST = struct.Struct(">HHI")
GRAVITY = 9.81
RECORD = struct.Struct(">III6i")


def request(command: int, count: int = 0) -> bytes:
    return REQUEST.pack(HEADER, command, count)


@dataclass(frozen=True)
class BoxSettings:
    """The active configuration the box's web server reports (netftapi2.xml)."""

    counts_per_force: float
    counts_per_torque: float
    force_unit: str
    torque_unit: str
    rate: float | None  # the RDT output rate, Hz


#: the units the guards' thresholds are in, as the box's configuration page writes them
NEWTON, NEWTON_METRE = {"n"}, {"nm", "n-m", "n m", "n.m"}


def box_settings(host: str, port: int, timeout: float) -> BoxSettings | None:
    """The counts per unit, units and RDT rate of the box's active configuration, from its web
    server (as ATI's own demo reads them), or None where it does not answer (a web server turned
    off or firewalled): the config's values then stand."""

    def page(query: str = "") -> dict[str, str]:
        with urllib.request.urlopen(f"http://{host}:{port}/netftapi2.xml{query}", timeout=timeout) as r:
            root = ElementTree.fromstring(r.read())
        return {e.tag.lower(): (e.text or "").strip() for e in root.iter()}

    try:
        fields = page()
        if "cfgcpf" not in fields and fields.get("setcfgsel"):  # the active configuration's own page
            fields = page(f"?index={int(fields['setcfgsel'])}")
        return BoxSettings(
            float(fields["cfgcpf"]),
            float(fields["cfgcpt"]),
            fields.get("scfgfu", ""),
            fields.get("scfgtu", ""),
            float(fields["comrdtrate"]) if fields.get("comrdtrate") else None,
        )
    except (OSError, ValueError, KeyError, ElementTree.ParseError):
        return None


def parse_record(data: bytes) -> tuple[int, int, int, np.ndarray]:
    """(rdt sequence, F/T sequence, status, six counts) of one RDT record."""
    if len(data) != RECORD.size:
        raise ValueError(f"RDT record must be {RECORD.size} bytes, got {len(data)}")
    rdt, ft, status, *counts = RECORD.unpack(data)
    return rdt, ft, status, np.array(counts, np.float64)


class WristRotation:
    """R_base_sensor as a sample arrives, for a sensor between flange and hand: the arm's tcp
    orientation, back to the flange, then the sensor's mount. The guards and the bias work in
    `base`, where the hand's weight does not turn with the tool (in the sensor frame, 1.1 kg of
    hand and object tilted by 45 degrees reads as 8 N, the carry guard's threshold). While the
    arm's state cannot be read (not yet connected, a reflex) the last good rotation stands: the
    arm then refuses to move anyway."""

    def __init__(self, arm: Arm, T_flange_tcp: np.ndarray, mount_rpy: Sequence[float]) -> None:
        self.arm = arm
        R_flange_sensor = Rotation.from_euler("xyz", mount_rpy).as_matrix()
        self.R_tcp_sensor = np.linalg.inv(T_flange_tcp)[:3, :3] @ R_flange_sensor
        self.last = np.eye(3)

    def __call__(self) -> np.ndarray:
        with contextlib.suppress(DeviceError):
            self.last = self.arm.tcp_pose()[:3, :3] @ self.R_tcp_sensor
        return self.last


@dataclass(frozen=True)
class _Sample:
    """One record as the box sent it: sensor frame, stamped on arrival."""

    force: np.ndarray
    torque: np.ndarray
    t: float
    status: int


class NetFTSensor(Device):
    """Implements robot.base.ForceTorqueSensor on an ATI Net F/T box.

    Wrenches are in the sensor frame unless `rotation` gives R_base_sensor at read time (the
    station passes the flange orientation times the mounting rotation)."""

    def __init__(self, config: NetFTConfig, rotation: Callable[[], np.ndarray] | None = None) -> None:
        super().__init__()
        self.config = config
        self.name = f"ATI Net F/T at {config.host}:{config.port}"
        self.rate = config.rate
        self.rotation = rotation
        self._socket: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._running = False
        self._cond = threading.Condition()
        self._stream: deque[_Sample] = deque(maxlen=4096)
        self._received = 0
        self._last_rdt: int | None = None
        self.lost_packets = 0
        self.status = 0  # the newest sample's status word (0 = healthy)
        self._bias = _Sample(np.zeros(3), np.zeros(3), 0.0, 0)  # sensor frame
        self.counts_per_force, self.counts_per_torque = config.counts_per_force, config.counts_per_torque
        self.settings: BoxSettings | None = None  # what the box's web server reported on connect

    # --- lifecycle ---------------------------------------------------------------------------
    def connect(self) -> None:
        if self.config.host is None:
            raise DeviceError("ATI Net F/T: hardware.ft.host is not set in the config")
        if self.config.http_port:
            self._adopt(box_settings(self.config.host, self.config.http_port, self.config.timeout))
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.settimeout(self.config.timeout)
        try:
            sock.connect((self.config.host, self.config.port))
            sock.send(request(CMD_START_STREAMING))
            first = sock.recv(RECORD.size * 4)
        except (TimeoutError, OSError) as err:
            sock.close()
            web = (
                ""
                if self.settings is not None or not self.config.http_port
                else "; its web server gave no settings either"
            )
            what = (
                f"did not answer within {self.config.timeout:.1f} s{web}"
                if isinstance(err, TimeoutError)
                else f"is unreachable ({err.strerror or err})"
            )
            raise DeviceError(
                f"{self.name} {what}: check hardware.ft.host and port, that the box is powered and its RDT "
                "output on (netftapi2 setup), and that it sits on this machine's network"
            ) from None
        self._socket = sock
        self._running = True
        self._ingest(first, time.monotonic())
        self._thread = threading.Thread(target=self._receive, name="netft-rdt", daemon=True)
        self._thread.start()
        super().connect()

    def _adopt(self, settings: BoxSettings | None) -> None:
        """Counts per unit and rate from the box itself: a config copied from another box, or a
        box set to pounds, would scale every force and guard threshold without a word."""
        self.settings = settings
        if settings is None:
            return
        force, torque = settings.force_unit.lower(), settings.torque_unit.lower()
        if (force and force not in NEWTON) or (torque and torque not in NEWTON_METRE):
            raise DeviceError(
                f"{self.name} reports forces in {settings.force_unit} and torques in {settings.torque_unit}: "
                "set N and Nm on its configuration page (the guards' thresholds are in newtons)"
            )
        self.counts_per_force, self.counts_per_torque = settings.counts_per_force, settings.counts_per_torque
        if settings.rate:
            if self.config.max_age < 2.0 / settings.rate:  # the config's own rate passed this check
                raise DeviceError(
                    f"{self.name} streams at {settings.rate:g} Hz (its RDT output rate): hardware.ft.max_age "
                    f"{self.config.max_age:g} s is shorter than two of its samples, so every read would be stale; "
                    "raise the box's rate on its configuration page, or max_age"
                )
            self.rate = settings.rate

    def disconnect(self) -> None:
        self._running = False
        if self._socket is not None:
            with contextlib.suppress(OSError):  # a box gone away cannot be told to stop
                self._socket.send(request(CMD_STOP))
        if self._thread is not None:
            self._thread.join(timeout=2 * self.config.timeout)
        if self._socket is not None:
            self._socket.close()
        self._socket, self._thread = None, None
        super().disconnect()

    # --- stream --------------------------------------------------------------------------------
    def _receive(self) -> None:
        assert self._socket is not None
        while self._running:
            try:
                data = self._socket.recv(RECORD.size * 4)
            except TimeoutError:
                continue  # judged by the reader: samples() times out with a clear error
            except OSError:
                break
            self._ingest(data, time.monotonic())

    def _ingest(self, data: bytes, arrived: float) -> None:
        """Parse a datagram into sensor-frame samples stamped with its arrival. Nothing slower
        happens on this thread (the arm's pose is read by the reader), so a fast box does not
        build a backlog whose old samples would read as fresh."""
        for offset in range(0, len(data) - RECORD.size + 1, RECORD.size):
            rdt, _, status, counts = parse_record(data[offset : offset + RECORD.size])
            if self._last_rdt is not None and rdt > self._last_rdt + 1:
                self.lost_packets += rdt - self._last_rdt - 1
            self._last_rdt = rdt
            with self._cond:
                self._stream.append(
                    _Sample(counts[:3] / self.counts_per_force, counts[3:] / self.counts_per_torque, arrived, status)
                )
                self._received += 1
                self.status = status
                self._cond.notify_all()

    def _wait_for(self, total: int, timeout: float) -> None:
        with self._cond:
            if not self._cond.wait_for(lambda: self._received >= total, timeout):
                raise DeviceError(
                    f"{self.name} stopped streaming: no sample for {timeout:.1f} s "
                    f"({self.lost_packets} packets lost so far)"
                )

    def _healthy(self, samples: list[_Sample]) -> list[_Sample]:
        """`samples`, or DeviceError on a non-zero status word among them (the box says it needs
        attention: a saturated or faulted transducer must not feed a guard, nor be zeroed on)."""
        bad = next((s for s in samples if s.status), None)
        if bad is not None:
            raise DeviceError(
                f"{self.name} reports status 0x{bad.status:08X}: the box needs attention (its web page "
                "shows the cause: a saturated transducer, a lost gauge); no force is read until it clears"
            )
        return samples

    def _wrenches(self, samples: list[_Sample]) -> list[Wrench]:
        """Healthy samples with the bias removed in the sensor frame (where the transducer's
        offset lives), then turned into `base` by the arm's orientation now."""
        self._healthy(samples)
        R = np.eye(3) if self.rotation is None else self.rotation()
        b = self._bias
        return [Wrench(R @ (s.force - b.force), R @ (s.torque - b.torque), s.t) for s in samples]

    @requires_connection
    def read(self) -> Wrench:
        """The latest sample, bias removed; DeviceError when it is older than `max_age` (a guard
        must not go on reading the last force a silent box sent)."""
        self._wait_for(1, self.config.timeout)
        with self._cond:
            latest = self._stream[-1]
        age = time.monotonic() - latest.t
        if age > self.config.max_age:
            raise DeviceError(
                f"{self.name} stopped streaming: the newest sample is {age:.2f} s old "
                f"({self.lost_packets} packets lost so far)"
            )
        return self._wrenches([latest])[0]

    def _next(self, count: int) -> list[_Sample]:
        with self._cond:
            start = self._received
        self._wait_for(start + count, self.config.timeout + count / self.rate)
        with self._cond:
            return list(self._stream)[-(self._received - start) :][:count]

    @requires_connection
    def samples(self, count: int) -> list[Wrench]:
        """The next `count` samples of the stream, bias removed."""
        return self._wrenches(self._next(count))

    @requires_connection
    def bias(self) -> None:
        """Zero the sensor at the current load: the mean of the next `bias_samples` samples, in
        the sensor frame (zero_hanging without a hand mass)."""
        self.zero_hanging(None)

    @requires_connection
    def zero_hanging(self, hand_mass: float | None) -> None:
        """Zero the transducer's own offset with the hand empty and still: the mean of the next
        `bias_samples` samples, less the hand's weight as the sensor bears it now (`hand_mass`,
        kg). The offset is fixed in the sensor frame and turns with the tool, so left in, a turn
        of the hand under a guard reads as a force (6 N of offset: 8.5 N at a quarter turn).
        After this a still, empty hand reads its own weight in `base` at any orientation.
        hand_mass None zeroes the hand's weight with the offset: exact for turns about the
        vertical, off by up to the weight's change for a tilt."""
        fresh = self._healthy(self._next(self.config.bias_samples))
        weight = np.zeros(3)
        if hand_mass:
            R = np.eye(3) if self.rotation is None else self.rotation()
            weight = R.T @ np.array([0.0, 0.0, -hand_mass * GRAVITY])
        force = np.mean([s.force for s in fresh], axis=0) - weight
        self._bias = _Sample(force, np.mean([s.torque for s in fresh], axis=0), 0.0, 0)

    @requires_connection
    def ensure_streaming(self) -> None:
        """Ask the box to stream again when it has gone quiet: it serves the last client that
        asked (`densepack check-hardware` starts and then stops it) and waits for a request after
        a power cycle. DeviceError when it sends nothing within the timeout."""
        with self._cond:
            fresh = bool(self._stream) and time.monotonic() - self._stream[-1].t <= self.config.max_age
            received = self._received
        if fresh:
            return
        assert self._socket is not None
        try:
            self._socket.send(request(CMD_START_STREAMING))
        except OSError as err:
            raise DeviceError(f"{self.name} is unreachable ({err.strerror or err})") from None
        self._wait_for(received + 1, self.config.timeout)

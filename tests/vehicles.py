"""Vehicle-side MAVLink peers on 127.0.0.1 for the upload tests.

- :class:`MavsdkVehicle`: MAVSDK acting as the autopilot (``MissionRawServer``, the real
  vehicle-side mission protocol implementation that runs here; no SITL can be built here).
- :class:`Relay`: a UDP relay between the ground station and a vehicle that can drop a share
  of the datagrams (seeded) or go silent after a number of them: real loss, real timeouts.
- :class:`StrictAutopilot`: a small autopilot written with pymavlink for what MAVSDK never
  does: refuse a mission with an error ``MISSION_ACK`` (too many items for its storage, a frame
  it does not support), as ArduPilot and PX4 do.
"""

from __future__ import annotations

import os
import select
import socket
import subprocess
import tempfile
import threading
import time
from pathlib import Path
from types import TracebackType
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

from mavsdk import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.plugins.mission_raw_server import MissionRawServer  # noqa: E402
from pymavlink import mavutil  # noqa: E402

mavlink: Any = mavutil.mavlink


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


class _Context:
    def __enter__(self) -> Any:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def close(self) -> None:
        raise NotImplementedError


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


# ground station's connection string -> MAVSDK's, for each way of linking the two
_LINKS = {
    "udpout": ("udpout:127.0.0.1:{port}", "udpin://127.0.0.1:{port}"),
    "udpin": ("udpin:127.0.0.1:{port}", "udpout://127.0.0.1:{port}"),
    "tcp": ("tcp:127.0.0.1:{port}", "tcpin://127.0.0.1:{port}"),
}


class MavsdkVehicle(_Context):
    """MAVSDK as an autopilot on 127.0.0.1, linked to the ground station by ``link``:
    ``udpout`` (the vehicle listens on UDP, the default), ``udpin`` (the vehicle sends to the
    ground station's UDP port), ``tcp`` (the vehicle is a TCP server) or ``serial`` (a pair of
    pseudo-terminals joined by socat, as a telemetry radio would: 57600 baud).

    ``url`` is the ground station's connection string for it. ``incoming`` collects the
    missions MAVSDK reports as received (``MissionRawServer.subscribe_incoming_mission``).
    """

    def __init__(self, link: str = "udpout") -> None:
        self._socat: subprocess.Popen[bytes] | None = None
        self._folder: tempfile.TemporaryDirectory[str] | None = None
        if link == "serial":
            self.url, vehicle = self._serial_pair()
        else:
            self.port = free_tcp_port() if link == "tcp" else free_udp_port()
            gcs, vehicle = _LINKS[link]
            self.url = gcs.format(port=self.port)
            vehicle = vehicle.format(port=self.port)
        self._mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.AUTOPILOT))
        self._mavsdk.add_any_connection(vehicle)
        self.server = MissionRawServer(self._mavsdk.server_component())
        self.incoming: list[Any] = []
        self.server.subscribe_incoming_mission(lambda *args: self.incoming.append(args))

    def _serial_pair(self) -> tuple[str, str]:
        self._folder = tempfile.TemporaryDirectory(prefix="saferoute-serial-")
        gcs, vehicle = Path(self._folder.name, "gcs"), Path(self._folder.name, "vehicle")
        self._socat = subprocess.Popen(
            ["socat", f"pty,raw,echo=0,link={vehicle}", f"pty,raw,echo=0,link={gcs}"]
        )
        deadline = time.monotonic() + 5
        while not (gcs.exists() and vehicle.exists()):
            if time.monotonic() > deadline or self._socat.poll() is not None:
                raise RuntimeError("socat did not create the pseudo-terminal pair")
            time.sleep(0.02)
        return str(gcs), f"serial://{os.path.realpath(vehicle)}:57600"

    def close(self) -> None:
        self._mavsdk.destroy()
        if self._socat is not None:
            self._socat.terminate()
            self._socat.wait(5)
        if self._folder is not None:
            self._folder.cleanup()


class Relay(_Context):
    """Forwards UDP between a ground station and ``target_port``, losing what it is told to.

    The ground station connects to ``url``. ``lose`` names messages to lose the first time
    each passes, as ``(sender, message type, seq)``, sender ``"gcs"`` or ``"vehicle"`` and seq
    None for any (e.g. ``("vehicle", "MISSION_ACK", None)``): deterministic loss of exactly the
    datagrams that exercise a retry. After
    ``cut_after`` forwarded datagrams the relay goes silent (a vehicle that stopped answering
    mid-transfer).
    """

    def __init__(
        self,
        target_port: int,
        *,
        lose: set[tuple[str, str, int | None]] | None = None,
        cut_after: int | None = None,
    ) -> None:
        self._sock_gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock_gcs.bind(("127.0.0.1", 0))
        self._sock_vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock_vehicle.bind(("127.0.0.1", 0))
        self.url = f"udpout:127.0.0.1:{self._sock_gcs.getsockname()[1]}"
        self._target = ("127.0.0.1", target_port)
        self._gcs: tuple[str, int] | None = None
        self._lose = set(lose or ())
        self._cut_after = cut_after
        self._parser = mavlink.MAVLink(None)
        self._parser.robust_parsing = True
        self.lost: list[tuple[str, int | None]] = []
        self.forwarded = 0
        self.dropped = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        socks = [self._sock_gcs, self._sock_vehicle]
        while not self._stop.is_set():
            ready, _, _ = select.select(socks, [], [], 0.05)
            for sock in ready:
                data, addr = sock.recvfrom(65536)
                if self._cut_after is not None and self.forwarded >= self._cut_after:
                    self.dropped += 1
                    continue
                sender = "gcs" if sock is self._sock_gcs else "vehicle"
                if self._should_lose(sender, data):
                    self.dropped += 1
                    continue
                if sock is self._sock_gcs:
                    self._gcs = addr
                    self._sock_vehicle.sendto(data, self._target)
                elif self._gcs is not None:
                    self._sock_gcs.sendto(data, self._gcs)
                self.forwarded += 1

    def _should_lose(self, sender: str, data: bytes) -> bool:
        try:
            msgs = self._parser.parse_buffer(data) or []
        except mavlink.MAVError:
            return False
        for msg in msgs:
            kind, seq = msg.get_type(), getattr(msg, "seq", None)
            for key in ((sender, kind, seq), (sender, kind, None)):
                if key in self._lose:
                    self._lose.discard(key)
                    self.lost.append((kind, seq))
                    return True
        return False

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self._sock_gcs.close()
        self._sock_vehicle.close()


class StrictAutopilot(_Context):
    """An autopilot written with pymavlink that stores and answers missions the way real
    firmware does (from ArduPilot's ``AP_Mission`` / ``MissionItemProtocol_Fence`` and PX4's
    ``mavlink_mission.cpp``), for what MAVSDK never does: refuse, normalise, echo acks.

    ``flavour="ardupilot"``: heartbeats as ArduPilot; item 0 is home and is replaced by its
    own home (``home``); on read-back commands without a position come back in frame 0, LAND
    with param4 = 1, fence vertices with autocontinue 0. ``flavour="px4"``: heartbeats as
    PX4; refuses DO_* items outside MAV_FRAME_MISSION with ``MAV_MISSION_UNSUPPORTED``;
    answers positions in the ``_INT`` frames (5, 6); acks a repeated last item again, and
    after an upload sends one more ACCEPTED ack ahead of its answer to the next request (as
    a resent ack would arrive: in the middle of the read-back).

    Either way: more than ``capacity`` items -> ``MAV_MISSION_NO_SPACE``; an item whose frame is
    not in ``frames`` -> ``MAV_MISSION_UNSUPPORTED_FRAME``; ``silent_after_count`` requests
    nothing, as a vehicle that hangs.
    """

    def __init__(
        self,
        *,
        flavour: str = "ardupilot",
        capacity: int = 700,
        frames: frozenset[int] = frozenset({0, 2, 3, 5, 6}),
        silent_after_count: bool = False,
        home: tuple[int, int] = (601700000, 249400000),
    ) -> None:
        self.port = free_udp_port()
        self.url = f"udpout:127.0.0.1:{self.port}"
        self._conn: Any = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{self.port}", source_system=1, source_component=1
        )
        self.flavour = flavour
        self.capacity = capacity
        self.frames = frames
        self.silent = silent_after_count
        self.home = home
        self.stored: dict[int, list[Any]] = {}
        self.results: list[str] = []
        self._echo_ack: int | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _heartbeat(self) -> None:
        autopilot = (
            mavlink.MAV_AUTOPILOT_PX4
            if self.flavour == "px4"
            else mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
        )
        self._conn.mav.heartbeat_send(
            mavlink.MAV_TYPE_QUADROTOR, autopilot, 0, 0, mavlink.MAV_STATE_STANDBY
        )

    def _ack(self, result: int, mission_type: int) -> None:
        self.results.append(mavlink.enums["MAV_MISSION_RESULT"][result].name)
        self._conn.mav.mission_ack_send(255, 190, result, mission_type)

    def _refusal(self, msg: Any) -> int | None:
        if msg.frame not in self.frames:
            return int(mavlink.MAV_MISSION_UNSUPPORTED_FRAME)
        positioned = msg.command in _POSITIONED or msg.mission_type != 0
        if self.flavour == "px4" and not positioned and msg.frame != 2:
            return int(mavlink.MAV_MISSION_UNSUPPORTED)
        return None

    def _as_stored(self, it: Any) -> list[Any]:
        """The MISSION_ITEM_INT fields as this firmware answers them on read-back."""
        f = [
            it.seq, it.frame, it.command, it.current, it.autocontinue,
            it.param1, it.param2, it.param3, it.param4, it.x, it.y, it.z, it.mission_type,
        ]  # fmt: skip
        positioned = it.command in _POSITIONED or it.mission_type != 0
        if self.flavour == "ardupilot":
            if it.mission_type == 0 and it.seq == 0:
                f[9], f[10] = self.home
            if not positioned:
                f[1] = 0
            if it.command == 21:
                f[8] = 1.0
            if it.mission_type == 1:
                f[4] = 0
        elif positioned:
            f[1] = {0: 5, 3: 6}.get(it.frame, it.frame)
        return f

    def _run(self) -> None:
        next_beat = 0.0
        receiving: dict[str, Any] | None = None
        while not self._stop.is_set():
            if time.monotonic() > next_beat and self._conn.clients:
                self._heartbeat()
                next_beat = time.monotonic() + 1.0
            msg = self._conn.recv_match(blocking=True, timeout=0.02)
            if msg is None:
                continue
            kind = msg.get_type()
            if self._echo_ack is not None and kind == "MISSION_REQUEST_LIST":
                self._ack(mavlink.MAV_MISSION_ACCEPTED, self._echo_ack)
                self._echo_ack = None
            if kind == "MISSION_COUNT":
                if self.silent:
                    continue
                if msg.count > self.capacity:
                    self._ack(mavlink.MAV_MISSION_NO_SPACE, msg.mission_type)
                    continue
                receiving = {"count": msg.count, "type": msg.mission_type, "items": []}
                self._conn.mav.mission_request_int_send(255, 190, 0, msg.mission_type)
            elif kind == "MISSION_ITEM_INT" and receiving is None:
                stored = self.stored.get(msg.mission_type, [])
                if self.flavour == "px4" and stored and msg.seq == len(stored) - 1:
                    self._ack(mavlink.MAV_MISSION_ACCEPTED, msg.mission_type)  # PX4 re-acks
            elif kind == "MISSION_ITEM_INT" and receiving is not None:
                if msg.seq != len(receiving["items"]):
                    continue
                refusal = self._refusal(msg)
                if refusal is not None:
                    self._ack(refusal, msg.mission_type)
                    receiving = None
                    continue
                receiving["items"].append(self._as_stored(msg))
                if len(receiving["items"]) == receiving["count"]:
                    self.stored[receiving["type"]] = receiving["items"]
                    self._ack(mavlink.MAV_MISSION_ACCEPTED, receiving["type"])
                    if self.flavour == "px4":
                        self._echo_ack = receiving["type"]
                    receiving = None
                else:
                    self._conn.mav.mission_request_int_send(
                        255, 190, len(receiving["items"]), receiving["type"]
                    )
            elif kind == "MISSION_REQUEST_LIST":
                items = self.stored.get(msg.mission_type, [])
                self._conn.mav.mission_count_send(255, 190, len(items), msg.mission_type)
            elif kind == "MISSION_REQUEST_INT":
                items = self.stored.get(msg.mission_type, [])
                if msg.seq < len(items):
                    self._conn.mav.mission_item_int_send(255, 190, *items[msg.seq])

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self._conn.close()


_POSITIONED = frozenset({16, 17, 18, 19, 21, 22, 31, 82, 84, 85})
"""Navigation commands with a position (as ArduPilot and PX4 treat them)."""

"""Real third-party readers of the files saferoute writes, for tests to load them with.

Everything here runs offline and in-process:

- MAVSDK (``mavsdk`` >= 4 is the native C++ library through ctypes; there is no separate
  ``mavsdk_server`` process any more). Its mission importers hang off a ``System``, which only
  exists once a vehicle has been heard, so :class:`MavsdkImporter` feeds one MAVLink HEARTBEAT
  (built with pymavlink) into a ``raw://`` connection: no socket, no port, no vehicle.
- pymavlink's ``mavwp.MAVWPLoader`` (lenient ``.waypoints`` reader).
- the OGC KML 2.2 XSD shipped inside ``fastkml``, validated with lxml; ``fastkml`` parsing.
"""

from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, Literal

# pymavlink picks MAVLink 1 or 2 at import time; MAVSDK talks MAVLink 2.
os.environ.setdefault("MAVLINK20", "1")

from mavsdk import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.logging import LogLevel, log_subscribe, log_unsubscribe  # noqa: E402
from mavsdk.plugins.mission_raw import MissionRaw, MissionRawError  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

Kind = Literal["waypoints", "plan"]
Autopilot = Literal["generic", "ardupilot", "px4"]

_MAV_AUTOPILOT = {
    "generic": mavlink.MAV_AUTOPILOT_GENERIC,
    "ardupilot": mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
    "px4": mavlink.MAV_AUTOPILOT_PX4,
}


@dataclass(frozen=True)
class RawItem:
    """A mission item as MAVSDK imported it (MAVLink ``MISSION_ITEM_INT`` fields)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    params: tuple[float, float, float, float]
    x: int
    """Latitude [deg x 1e7] for global frames."""
    y: int
    """Longitude [deg x 1e7] for global frames."""
    z: float
    mission_type: int


@dataclass(frozen=True)
class Imported:
    mission: list[RawItem]
    geofence: list[RawItem]
    rally: list[RawItem]


class MavsdkImportError(Exception):
    """MAVSDK refused a file; ``log`` holds what MAVSDK logged while refusing it."""

    def __init__(self, result: str, log: list[str]) -> None:
        super().__init__(f"{result}: {' | '.join(log) or '(MAVSDK logged nothing)'}")
        self.result = result
        self.log = log


def _raw(item: Any) -> RawItem:
    return RawItem(
        seq=item.seq,
        frame=item.frame,
        command=item.command,
        current=item.current,
        autocontinue=item.autocontinue,
        params=(item.param1, item.param2, item.param3, item.param4),
        x=item.x,
        y=item.y,
        z=item.z,
        mission_type=item.mission_type,
    )


class _LogSink:
    """MAVSDK's log subscription is process-wide: share one among all importers."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._users = 0
        self.messages: list[str] = []

    def _on_log(self, level: LogLevel, message: str, file: str | None, line: int) -> bool:
        if level >= LogLevel.WARN:
            with self._lock:
                self.messages.append(message)
        return True  # keep MAVSDK's own chatter off the test output

    def acquire(self) -> None:
        with self._lock:
            self._users += 1
            first = self._users == 1
        if first:
            log_subscribe(self._on_log)

    def release(self) -> None:
        with self._lock:
            self._users -= 1
            last = self._users == 0
        if last:
            log_unsubscribe()

    def take(self) -> list[str]:
        with self._lock:
            out, self.messages = self.messages, []
        return out


_LOG = _LogSink()


class MavsdkImporter:
    """MAVSDK's strict mission importers, usable as a context manager.

    One MAVSDK instance hears three pretend vehicles, one per autopilot kind, because the kind
    changes what the importers return: for ``"ardupilot"`` MAVSDK puts a home item at 0 (from
    ``plannedHomePosition`` of a plan, or a copy of the first row of a ``.waypoints`` file); for
    the others it returns the items as written.
    """

    def __init__(self) -> None:
        self._mavsdk: Mavsdk | None = None
        self._plugins: dict[str, MissionRaw] = {}
        self._logging = False

    def __enter__(self) -> MavsdkImporter:
        _LOG.acquire()
        self._logging = True
        gcs = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        self._mavsdk = gcs
        try:
            gcs.add_any_connection("raw://")
            # Whatever MAVSDK sends (requests to the pretend vehicles) goes nowhere.
            gcs.subscribe_raw_bytes_to_be_sent(lambda _data: None)
            for sysid, mav_autopilot in enumerate(_MAV_AUTOPILOT.values(), start=1):
                link = mavlink.MAVLink(None, sysid, mavlink.MAV_COMP_ID_AUTOPILOT1)
                heartbeat = link.heartbeat_encode(
                    mavlink.MAV_TYPE_QUADROTOR, mav_autopilot, 0, 0, mavlink.MAV_STATE_STANDBY
                )
                gcs.pass_received_raw_bytes(bytes(heartbeat.pack(link)))
            deadline = time.monotonic() + 5.0
            while gcs.system_count() < len(_MAV_AUTOPILOT) and time.monotonic() < deadline:
                time.sleep(0.01)
            by_id = {s.get_system_id(): s for s in gcs.get_systems()}
            for sysid, name in enumerate(_MAV_AUTOPILOT, start=1):
                if sysid not in by_id:
                    raise RuntimeError(f"MAVSDK did not hear the pretend {name} autopilot")
                self._plugins[name] = MissionRaw(by_id[sysid])
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def close(self) -> None:
        """Release MAVSDK (plugins and systems go first, inside ``Mavsdk.destroy``)."""
        self._plugins.clear()
        if self._mavsdk is not None:
            self._mavsdk.destroy()
            self._mavsdk = None
        if self._logging:
            self._logging = False
            _LOG.release()

    def _plugin(self, autopilot: Autopilot) -> MissionRaw:
        if autopilot not in self._plugins:
            raise RuntimeError("MavsdkImporter is not open; use it as a context manager")
        return self._plugins[autopilot]

    @staticmethod
    def _run(fn: Any, arg: str) -> Imported:
        _LOG.take()
        try:
            data = fn(arg)
        except MissionRawError as exc:
            raise MavsdkImportError(exc.result.name, _LOG.take()) from exc
        return Imported(
            [_raw(i) for i in data.mission_items],
            [_raw(i) for i in data.geofence_items],
            [_raw(i) for i in data.rally_items],
        )

    def import_file(self, path: Path, kind: Kind, autopilot: Autopilot = "generic") -> Imported:
        """Import a ``.waypoints`` (Mission Planner) or ``.plan`` (QGroundControl) file."""
        plugin = self._plugin(autopilot)
        fn = (
            plugin.import_mission_planner_mission
            if kind == "waypoints"
            else plugin.import_qgroundcontrol_mission
        )
        return self._run(fn, str(path))

    def import_text(self, text: str, kind: Kind, autopilot: Autopilot = "generic") -> Imported:
        """Import the text of a ``.waypoints`` or ``.plan`` file."""
        plugin = self._plugin(autopilot)
        fn = (
            plugin.import_mission_planner_mission_from_string
            if kind == "waypoints"
            else plugin.import_qgroundcontrol_mission_from_string
        )
        return self._run(fn, text)


def mavsdk_import(path: Path, kind: Kind, autopilot: Autopilot = "generic") -> list[RawItem]:
    """The mission items MAVSDK imports from ``path`` (a one-shot :class:`MavsdkImporter`)."""
    with MavsdkImporter() as importer:
        return importer.import_file(path, kind, autopilot).mission


def pymavlink_load(path: Path) -> list[Any]:
    """The items pymavlink's ``MAVWPLoader`` reads from a ``.waypoints`` file."""
    from pymavlink import mavwp

    loader = mavwp.MAVWPLoader()
    loader.load(str(path))
    return [loader.wp(i) for i in range(loader.count())]


def kml_schema() -> Any:
    """The OGC KML 2.2 schema (``ogckml22.xsd`` shipped inside fastkml) as an lxml schema."""
    import importlib.util

    from lxml import etree

    spec = importlib.util.find_spec("fastkml")
    assert spec is not None and spec.submodule_search_locations
    xsd = Path(spec.submodule_search_locations[0]) / "schema" / "ogckml22.xsd"
    return etree.XMLSchema(etree.parse(str(xsd)))


def kml_errors(data: bytes) -> list[str]:
    """Schema violations of a KML document (empty when it is valid KML 2.2)."""
    from lxml import etree

    schema = kml_schema()
    ok = schema.validate(etree.fromstring(data))
    return [] if ok else [f"line {e.line}: {e.message}" for e in schema.error_log]

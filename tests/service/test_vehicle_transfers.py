"""Transfers to a vehicle (services/worker/uploads.py): one at a time, under a lock renewed
while the transfer runs, refused to a second one until the deadline and freed at the end; and
a retry reads the vehicle back before it sends again."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from redis import Redis

from saferoute.transfer import TransferTimeout
from service_helpers import REPO
from services.core import blobs, keys, tenants, uploads
from services.core.settings import Settings
from services.worker.uploads import ATTEMPTED, HeldLock, VehicleBusyError
from vehicles import MavsdkVehicle


def test_the_lock_outlives_its_ttl_while_held_and_is_freed(quiet_redis: Redis) -> None:
    deadline = time.monotonic() + 30
    with HeldLock(quiet_redis, "hexa", deadline, ttl_s=1.0) as held:
        time.sleep(2.5)  # longer than the TTL: only the renewals keep it
        assert quiet_redis.exists(keys.vehicle_lock("hexa"))
        assert not held.lost
        held.check()
        with (
            pytest.raises(VehicleBusyError),
            HeldLock(quiet_redis, "hexa", time.monotonic() + 0.5, ttl_s=1.0),
        ):
            pass
    assert not quiet_redis.exists(keys.vehicle_lock("hexa"))


def test_a_lost_lock_or_a_passed_deadline_stops_the_transfer(quiet_redis: Redis) -> None:
    with HeldLock(quiet_redis, "quad", time.monotonic() + 30, ttl_s=0.6) as held:
        quiet_redis.delete(keys.vehicle_lock("quad"))  # expired, or taken over
        time.sleep(0.5)
        assert held.lost
        with pytest.raises(TransferTimeout, match="lock was lost"):
            held.check()
    with HeldLock(quiet_redis, "quad", time.monotonic() + 0.2, ttl_s=5) as held:
        time.sleep(0.3)
        with pytest.raises(TransferTimeout, match="deadline"):
            held.check()


def test_a_retry_reads_the_vehicle_back_before_it_sends_again(
    quiet_redis: Redis, tmp_path: Path
) -> None:
    """An upload whose earlier run may have reached the vehicle (it marked ``attempted`` and
    then died) is not sent blindly: the read-back finds the mission there, nothing is sent."""
    kw = quiet_redis.connection_pool.connection_kwargs
    redis_url = f"redis://{kw['host']}:{kw['port']}/0"
    mission_id = "msn-" + "7" * 32
    route = {
        "mission": {
            "waypoints": [{"lat": 60.1680, "lon": 24.9380}, {"lat": 60.1702, "lon": 24.9440}],
            "altitude_m": 40.0,
            "speed_mps": 6.0,
        }
    }
    with MavsdkVehicle() as sim:
        env = {k: v for k, v in os.environ.items() if not k.startswith("SAFEROUTE_")}
        env.update(
            {
                "REDIS_URL": redis_url,
                "SAFEROUTE_VEHICLES": json.dumps({"sim": sim.url}),
                "SAFEROUTE_VEHICLE_TENANTS": json.dumps({"sim": ["ops"]}),
                "SAFEROUTE_BLOBS_DIR": str(tmp_path),
            }
        )
        settings = Settings(
            redis_url=redis_url,
            vehicles={"sim": sim.url},
            vehicle_tenants={"sim": ["ops"]},
            blobs_dir=tmp_path,
        )
        # the finished mission's route document, as the plans worker stores it (a blob)
        digest = blobs.store(settings).put(json.dumps(route).encode())
        finished_mission = {  # the fields uploads read (services.core.alternatives)
            "blob_route": digest,
            "status": "finished",
            tenants.FIELD: "ops",
            "receipt": json.dumps({"length_m": 560.0}),
        }
        quiet_redis.hset(keys.mission_record(mission_id), mapping=finished_mission)

        def upload(attempted_before: bool) -> dict[str, Any]:
            upload_id, created = uploads.submit(
                quiet_redis, settings, "ops", mission_id, "sim", False, 20.0
            )
            assert created
            record = keys.upload_record(upload_id)
            if attempted_before:
                quiet_redis.hset(record, ATTEMPTED, "1")
            worker = [sys.executable, "-m", "services.worker", "uploads", "--burst"]
            ran = subprocess.run(worker, env=env, cwd=REPO, capture_output=True, timeout=180)
            raw = quiet_redis.hgetall(record)
            assert raw[b"status"] == b"finished", (raw.get(b"error"), ran.stderr.decode()[-2000:])
            stored = blobs.store(settings).get(raw[b"blob_result"].decode())
            result: dict[str, Any] = json.loads(stored)
            return result

        first = upload(attempted_before=False)
        assert first["verified"] and len(sim.incoming) == 1
        retried = upload(attempted_before=True)
        assert retried["verified"]
        assert "found on the vehicle from an earlier attempt" in retried["compared"]
        assert len(sim.incoming) == 1, "the retry sent nothing: the read-back decided"

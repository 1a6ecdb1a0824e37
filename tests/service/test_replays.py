"""The replay endpoint. The replay itself is one library call (``saferoute.replay``); while
that module does not exist the endpoint says so (501) instead of pretending."""

from __future__ import annotations

import importlib.util

from service_helpers import Service, mission_body

HAS_REPLAY = importlib.util.find_spec("saferoute.replay") is not None


def _finished_mission(service: Service) -> str:
    r = service.http.post("/v1/missions", json=mission_body("replays"))
    mission_id: str = r.json()["mission_id"]
    assert service.wait(f"/v1/missions/{mission_id}")["status"] == "finished"
    return mission_id


def test_replay_request_validation(service: Service) -> None:
    mission_id = _finished_mission(service)
    url = f"/v1/missions/{mission_id}/replays"
    if not HAS_REPLAY:
        r = service.http.post(url, data={"strategy": "replan", "dataset": "rush-hour"})
        assert r.status_code == 501 and "saferoute.replay" in r.json()["detail"]
        return
    neither = service.http.post(url, data={"strategy": "replan"})
    assert neither.status_code == 422 and "exactly one of" in neither.text
    unknown = service.http.post(url, data={"strategy": "replan", "dataset": "no-such-set"})
    assert unknown.status_code == 422 and "no track dataset" in unknown.text
    missing = service.http.post(
        "/v1/missions/msn-" + "0" * 32 + "/replays",
        data={"strategy": "replan"},
        files={"tracks": ("t.csv", b"x\n")},
    )
    assert missing.status_code in (404, 422)


def test_unreadable_tracks_fail_the_replay_with_a_reason(service: Service) -> None:
    mission_id = _finished_mission(service)
    url = f"/v1/missions/{mission_id}/replays"
    if not HAS_REPLAY:
        assert service.http.post(url, data={"strategy": "replan"}).status_code == 501
        return
    from saferoute import replay

    strategy = sorted(getattr(replay, "STRATEGIES", ["replan"]))[0]
    r = service.http.post(
        url, data={"strategy": strategy}, files={"tracks": ("t.csv", b"not,a,track\n1,2\n")}
    )
    assert r.status_code == 202, r.text
    done = service.wait(f"/v1/replays/{r.json()['replay_id']}", timeout_s=120)
    assert done["status"] == "failed" and done["error"], done

"""Replays over HTTP: a finished mission flown through tracks by the real library
(``saferoute.replay.run_replay``) in the replays worker."""

from __future__ import annotations

from service_helpers import GOAL, START, Service, mission_body, tracks_csv


def _finished_mission(service: Service) -> str:
    r = service.http.post("/v1/missions", json=mission_body("replays"))
    mission_id: str = r.json()["mission_id"]
    assert service.wait(f"/v1/missions/{mission_id}")["status"] == "finished"
    return mission_id


def test_replay_of_a_finished_mission_reports_metrics(service: Service) -> None:
    mission_id = _finished_mission(service)
    url = f"/v1/missions/{mission_id}/replays"
    csv = tracks_csv()
    r = service.http.post(url, data={"strategy": "dynamic"}, files={"tracks": ("t.csv", csv)})
    assert r.status_code == 202, r.text
    replay_id = r.json()["replay_id"]
    done = service.wait(f"/v1/replays/{replay_id}", timeout_s=120)
    assert done["status"] == "finished", done
    m = done["metrics"]
    assert m["strategy"] == "dynamic" and m["frames"] > 0 and m["path_length_m"] > 0
    assert m["settings"]["speed_mps"] == 8.0 and m["settings"]["altitude_m"] == 50.0
    assert m["start"] == START and m["goal"] == GOAL
    again = service.http.post(url, data={"strategy": "dynamic"}, files={"tracks": ("x.csv", csv)})
    assert again.json()["replay_id"] == replay_id and again.json()["created"] is False
    static = service.http.post(
        url, data={"strategy": "static", "speed_mps": "6"}, files={"tracks": ("t.csv", csv)}
    )
    assert static.json()["replay_id"] != replay_id
    other = service.wait(f"/v1/replays/{static.json()['replay_id']}", timeout_s=120)
    assert other["status"] == "finished" and other["metrics"]["settings"]["speed_mps"] == 6.0


def test_replay_from_a_server_side_dataset(service: Service) -> None:
    mission_id = _finished_mission(service)
    (service.tracks_dir / "crossing.csv").write_bytes(tracks_csv(2, 60))
    r = service.http.post(
        f"/v1/missions/{mission_id}/replays", data={"strategy": "straight", "dataset": "crossing"}
    )
    assert r.status_code == 202, r.text
    done = service.wait(f"/v1/replays/{r.json()['replay_id']}", timeout_s=120)
    assert done["status"] == "finished", done
    assert done["request"]["tracks"] == {"dataset": "crossing"}


def test_replay_requests_are_checked(service: Service) -> None:
    mission_id = _finished_mission(service)
    url = f"/v1/missions/{mission_id}/replays"
    unknown = service.http.post(url, data={"strategy": "zigzag", "dataset": "crossing"})
    assert (
        unknown.status_code == 422 and "accepted: ['dynamic', 'static', 'straight']" in unknown.text
    )
    neither = service.http.post(url, data={"strategy": "static"})
    assert neither.status_code == 422 and "exactly one of" in neither.text
    missing = service.http.post(url, data={"strategy": "static", "dataset": "no-such-set"})
    assert missing.status_code == 422 and "no track dataset" in missing.text
    nobody = service.http.post(
        "/v1/missions/msn-" + "0" * 32 + "/replays",
        data={"strategy": "static"},
        files={"tracks": ("t.csv", tracks_csv(1, 5))},
    )
    assert nobody.status_code == 404


def test_unreadable_tracks_are_refused_with_line_numbers(service: Service) -> None:
    mission_id = _finished_mission(service)
    url = f"/v1/missions/{mission_id}/replays"
    bad = b"track_id,time_s,lat,lon\np1,0,60.17,24.94\np1,1,abc,24.94\np1,2,60.17,999\n"
    r = service.http.post(url, data={"strategy": "static"}, files={"tracks": ("t.csv", bad)})
    assert r.status_code == 422, r.text
    msg = r.json()["detail"][0]["msg"]
    assert "line 3: lat 'abc' is not a number" in msg, msg
    assert "line 4: lon 999.0 is outside -180..180" in msg, msg
    assert "/tmp" not in msg and "saferoute-upload" not in msg, "no server path in the answer"
    no_header = service.http.post(
        url, data={"strategy": "static"}, files={"tracks": ("t.csv", b"1,2,3\n")}
    )
    assert no_header.status_code == 422 and "header" in no_header.text, no_header.text


def test_a_bad_server_side_dataset_fails_the_replay_with_the_reason(service: Service) -> None:
    mission_id = _finished_mission(service)
    (service.tracks_dir / "broken.csv").write_bytes(b"track_id,time_s,lat,lon\np1,0,abc,24.94\n")
    r = service.http.post(
        f"/v1/missions/{mission_id}/replays", data={"strategy": "static", "dataset": "broken"}
    )
    assert r.status_code == 202, r.text
    done = service.wait(f"/v1/replays/{r.json()['replay_id']}", timeout_s=60)
    assert done["status"] == "failed"
    assert "lat 'abc' is not a number" in done["error"], done["error"]

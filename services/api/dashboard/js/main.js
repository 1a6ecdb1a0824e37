// The dashboard's entry point: the API-key field and the three views, chosen by the URL hash
// (#/missions, #/missions/<id>, #/replays/<id>,<id>,<id>).

import { apiKey, notice, setApiKey } from "./api.js";
import { hideMissions, initMissions, loadArea, showMissions } from "./missions.js";
import { hideReplay, initReplay, showReplay } from "./replay.js";
import { hideRoute, initRoute, showRoute } from "./route.js";
import { $ } from "./util.js";

const VIEWS = ["view-missions", "view-route", "view-replay"];

function show(id) {
  for (const v of VIEWS) $(v).hidden = v !== id;
}

function route() {
  const hash = location.hash || "#/missions";
  const mission = hash.match(/^#\/missions\/(msn-[0-9a-f]{32})$/);
  const replays = hash.match(/^#\/replays\/((?:rpl-[0-9a-f]{32},?){1,3})$/);
  hideMissions(); hideRoute(); hideReplay();
  if (mission) {
    show("view-route");
    showRoute(mission[1]);
  } else if (replays) {
    show("view-replay");
    showReplay(replays[1].split(",").filter(Boolean));
  } else {
    show("view-missions");
    showMissions();
  }
}

function init() {
  $("api-key").value = apiKey();
  $("key-form").addEventListener("submit", (event) => {
    event.preventDefault();
    setApiKey($("api-key").value.trim());
    notice("");
    loadArea();
    route();
  });
  initMissions();
  initRoute();
  initReplay();
  window.addEventListener("hashchange", route);
  route();
}

init();

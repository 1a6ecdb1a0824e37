// The route view: the mission's progress, then its route over the weight map against the
// straight line (with its zones, the obstacles too tall for it and the people on the ground),
// the risk receipt and its zones, obstacles and ground risk sections, the alternative routes
// side by side with the control to pick one to fly, the files for every ground station, and
// the replay form.

import { getJson, postJson, request } from "./api.js";
import { Layers } from "./layers.js";
import { drawBase, loadMap, polyline, svgEl, toPixel, unit } from "./mapview.js";
import { $, el, fmt, poll, pct } from "./util.js";
import { drawZones } from "./zones.js";

const FORMATS = [
  ["plan", "QGroundControl .plan"],
  ["waypoints", "Mission Planner .waypoints"],
  ["kml", "KML"],
  ["geojson", "GeoJSON"],
  ["png", "PNG preview"],
  ["kmz", "DJI WPML .kmz"],
  ["oi.json", "UTM operational intent .oi.json"],
  ["fb.json", "Flight Blender declaration .fb.json"],
  ["json", "JSON (route, receipt, pixel path)"],
];
const CLASSES = ["danger", "neutral", "safe", "nodata"];
// one colour per alternative, told apart from the weight map, the zones and each other
export const ALTERNATIVE_RGB = [
  [30, 90, 255], [0, 170, 160], [230, 0, 126], [120, 80, 20], [90, 90, 90],
];
let stop = null;
let missionId = null;
let layers = null;

function status(text, isError = false) {
  $("route-status").textContent = text;
  $("route-status").classList.toggle("error", isError);
}

function receiptRows(receipt) {
  const r = receipt.route, s = receipt.straight;
  const rows = [
    ["length", `${fmt(r.length_m, 0)} m (${receipt.detour_pct >= 0 ? "+" : ""}${fmt(receipt.detour_pct, 1)} % detour)`,
      `${fmt(s.length_m, 0)} m`],
    ["risk cost (line integral of the weights)", `${fmt(r.cost, 0)} (${fmt(receipt.risk_reduction_pct, 1)} % less)`,
      fmt(s.cost, 0)],
    ...CLASSES.map((c) => [`over ${c} ground`, pct(r.share[c] ?? 0), pct(s.share[c] ?? 0)]),
    ["waypoints", String(r.waypoints), String(s.waypoints)],
  ];
  const tbody = $("receipt").tBodies[0];
  tbody.replaceChildren(...rows.map(([name, a, b]) => el("tr", {},
    el("th", { scope: "row", text: name }), el("td", { class: "num", text: a }),
    el("td", { class: "num", text: b }))));
}

async function download(fmtName) {
  const response = await request(`/v1/missions/${missionId}/route.${fmtName}`);
  const url = URL.createObjectURL(await response.blob());
  const a = el("a", { href: url, download: `${missionId}.${fmtName}` });
  document.body.append(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(url), 10000);
}

function downloads() {
  $("downloads").replaceChildren(...FORMATS.map(([f, label]) => {
    const b = el("button", { type: "button", text: label, "data-format": f });
    b.addEventListener("click", () => download(f).catch((err) => status(err.message, true)));
    return el("li", {}, b);
  }));
}

const rgb = (c) => `rgb(${c.join(" ")})`;

function drawPath(layer, path, colour, cls, width) {
  polyline(path, { stroke: "#fff", "stroke-width": width + 3, "vector-effect": "non-scaling-stroke" },
    layer);
  return polyline(path, {
    stroke: colour, "stroke-width": width, "vector-effect": "non-scaling-stroke", class: cls,
  }, layer);
}

function marker(layer, g, at, cls, title) {
  if (!at || at.lat === undefined) return;
  const u = unit(g);
  const [c, r] = toPixel(g, at.lat, at.lon);
  const shape = cls === "densest"
    ? svgEl("circle", { cx: c, cy: r, r: 6 * u, fill: "#fff", stroke: "rgb(128 0 38)",
      "stroke-width": 3, "vector-effect": "non-scaling-stroke", class: cls }, layer)
    : svgEl("rect", { x: c - 4 * u, y: r - 4 * u, width: 8 * u, height: 8 * u,
      fill: "rgb(120 40 160)", stroke: "#fff", "stroke-width": 1.5,
      transform: `rotate(45 ${c} ${r})`, "vector-effect": "non-scaling-stroke", class: cls },
    layer);
  svgEl("title", {}, shape).textContent = title;
}

const latlon = (at) => (at ? `${fmt(at.lat ?? at[0], 6)}, ${fmt(at.lon ?? at[1], 6)}` : "-");

async function alternativeDocs(view) {
  const alts = view.alternatives || [];
  if (alts.length < 2) return [];
  return Promise.all(alts.map(async (a) => {
    const url = (a.links && a.links.json) ||
      `/v1/missions/${missionId}/alternatives/${a.index}/route.json`;
    return { ...a, doc: await getJson(url) };
  }));
}

async function drawRoute(view) {
  const doc = await getJson(`/v1/missions/${missionId}/route.json`);
  const map = await loadMap(view.map_id);
  const g = map.georef, u = unit(g);
  const layer = drawBase($("route-map"), map);
  const req = view.request;
  const receipt = doc.receipt || view.receipt;
  try {
    // the zones that apply to the flight, as the mission's GeoJSON carries them (the
    // tenant's zone sets and the server's)
    const gj = await getJson(`/v1/missions/${missionId}/route.geojson`);
    drawZones(layer, g, gj.features.filter((f) => f.properties && f.properties.kind === "zone"));
  } catch (err) {
    status(`Could not draw the zones: ${err.message}`, true);
  }
  const [c0, r0] = toPixel(g, req.start.lat, req.start.lon);
  const [c1, r1] = toPixel(g, req.goal.lat, req.goal.lon);
  svgEl("line", {
    x1: c0, y1: r0, x2: c1, y2: r1, stroke: "#111", "stroke-width": 2,
    "stroke-dasharray": "8 6", "vector-effect": "non-scaling-stroke", class: "straight",
  }, layer);
  const alts = await alternativeDocs(view);
  const chosen = view.chosen ?? (alts.length ? alts[0].index : 0);
  alts.forEach((a, k) => {
    if (a.index === chosen) return; // drawn last, on top, as the route
    const path = a.doc.pixel_path.map(([r, c]) => [c, r]);
    const line = drawPath(layer, path, rgb(ALTERNATIVE_RGB[k % ALTERNATIVE_RGB.length]),
      `alternative alternative-${a.index}`, 2.5);
    line.setAttribute("stroke-dasharray", "10 4");
  });
  const path = doc.pixel_path.map(([r, c]) => [c, r]);
  const k = Math.max(0, alts.findIndex((a) => a.index === chosen));
  const line = drawPath(layer, path, rgb(ALTERNATIVE_RGB[alts.length ? k : 0]), "route", 3);
  if (alts.length) line.classList.add(`alternative-${chosen}`);
  const wps = doc.mission.waypoints;
  wps.forEach((w, i) => {
    const [c, r] = toPixel(g, w.lat, w.lon);
    const first = i === 0, last = i === wps.length - 1;
    svgEl("circle", {
      cx: c, cy: r, r: (first || last ? 4 : 2) * u, class: first || last ? "endpoint" : "waypoint",
      fill: first ? "#fff" : last ? "#000" : "rgb(0 20 110)", stroke: "#fff",
      "stroke-width": 1.5, "vector-effect": "non-scaling-stroke",
    }, layer);
  });
  const gr = receipt.ground_risk, ob = receipt.obstacles;
  if (gr) marker(layer, g, gr.at, "densest", `densest place: ${fmt(gr.max_density_per_km2, 0)} people/km²`);
  if (ob && ob.nearest_too_tall) {
    const t = ob.nearest_too_tall;
    marker(layer, g, { lat: t.at[0], lon: t.at[1] }, "too-tall",
      `nearest obstacle too tall: ${fmt(t.height_m, 1)} m, ${fmt(t.distance_m, 1)} m away`);
  }
  receiptRows(receipt);
  receiptSections(receipt);
  alternativesTable(alts, chosen);
  downloads();
  const time = gr && gr.local_time
    ? { hour: Number(gr.local_time.slice(11, 13)), day: dayType(gr.local_time) } : null;
  await layers.attach(view.map_id, {
    altitude_m: (ob && ob.altitude_m) ?? req.altitude_m, clearance_m: ob && ob.clearance_m,
    lateral_m: ob && ob.lateral_m, start: [req.start.lat, req.start.lon],
  }, time);
}

// "2026-06-01T09:00+03:00" -> the profile's day type of that local date
function dayType(localIso) {
  const [y, m, d] = localIso.slice(0, 10).split("-").map(Number);
  const wd = new Date(Date.UTC(y, m - 1, d)).getUTCDay();
  return wd === 6 ? "saturday" : wd === 0 ? "sunday" : "weekday";
}

function facts(sectionId, rows) {
  const section = $(sectionId);
  section.hidden = !rows.length;
  section.querySelector("tbody").replaceChildren(...rows.map(([name, value]) => el("tr", {},
    el("th", { scope: "row", text: name }), el("td", { text: value }))));
}

function receiptSections(receipt) {
  const gr = receipt.ground_risk;
  facts("receipt-ground-risk", !gr ? [] : [
    ["iGRC", gr.igrc === null ? "beyond SORA (certified category)" : String(gr.igrc)],
    ["densest place", `${fmt(gr.max_density_per_km2, 0)} people/km² (${gr.density_band}) at ` +
      `${latlon(gr.at)}, leg ${gr.at ? gr.at.leg : "-"}`],
    ["local time", gr.local_time || "-"],
    ["best hour", gr.best_hour ? `iGRC ${gr.best_hour.igrc} at ` +
      `${String(gr.best_hour.hour).padStart(2, "0")}:00 (${fmt(gr.best_hour.max_density_per_km2, 0)} people/km²)` : "-"],
    ["flight geography + buffer", `${fmt(gr.flight_geography_m, 0)} m + ${fmt(gr.ground_risk_buffer_m, 0)} m (${gr.buffer_rule})`],
    ["adjacent area", gr.adjacent_area && gr.adjacent_area.max_density_per_km2 !== undefined
      ? `up to ${fmt(gr.adjacent_area.max_density_per_km2, 0)} people/km²` +
        (gr.adjacent_area.note ? `; ${gr.adjacent_area.note}` : "")
      : (gr.adjacent_area && gr.adjacent_area.note) || "-"],
    ["limit", gr.max_igrc === null || gr.max_igrc === undefined ? "none" : `iGRC ≤ ${gr.max_igrc}`],
    ...(gr.note ? [["note", gr.note]] : []),
  ]);
  const ob = receipt.obstacles;
  facts("receipt-obstacles", !ob ? [] : !ob.known ? [["obstacles", ob.note || "not known"]] : [
    ["altitude, clearance, margin", `${fmt(ob.altitude_m, 0)} m, ${fmt(ob.clearance_m, 0)} m above, ${fmt(ob.lateral_m, 0)} m beside`],
    ["least clearance", `${fmt(ob.min_clearance_m, 1)} m`],
    ["highest obstacle near the route", ob.highest
      ? `${fmt(ob.highest.height_m, 1)} m at ${latlon(ob.highest.at)}` : "-"],
    ["nearest obstacle too tall", ob.nearest_too_tall
      ? `${fmt(ob.nearest_too_tall.height_m, 1)} m, ${fmt(ob.nearest_too_tall.distance_m, 1)} m from the route`
      : "none on the map"],
    ...(ob.terrain ? [["terrain", ob.terrain.known
      ? `rises ${fmt(ob.terrain.max_rise_m, 1)} m` + (ob.terrain.warnings.length ? `; ${ob.terrain.warnings.join("; ")}` : "")
      : ob.terrain.note]] : []),
  ]);
  const z = receipt.zones;
  const section = $("receipt-zones");
  section.hidden = !z;
  if (!z) return;
  section.querySelector(".zones-summary").textContent =
    `${z.applied} zone(s) apply to this flight, ${z.blocking} of them blocking; margin ` +
    `${fmt(z.margin_m, 0)} m; AMSL limits read ${z.amsl_rule === "terrain model" ? "against the terrain model" : "conservatively"}.`;
  section.querySelector("tbody").replaceChildren(...(z.zones || []).map((e) => el("tr",
    { "data-zone-id": e.id },
    el("th", { scope: "row", text: `${e.id} ${e.name}${e.advisory ? " (advisory)" : ""}` }),
    el("td", { text: e.restriction }),
    el("td", { text: e.authorised ? "yes" : "no" }),
    el("td", { class: "num", text: `${fmt(e.metres_inside, 1)} m` }),
    el("td", { class: "num", text: `${fmt(e.distance_m, 1)} m` }),
    el("td", { text: (e.active || []).map((a) => `${a.from.slice(11, 16)}-${a.to.slice(11, 16)}`).join(", ") }))));
  section.querySelector(".notes").replaceChildren(...(z.notes || []).map((n) => el("li", { text: n })));
}

function alternativesTable(alts, chosen) {
  const box = $("route-alternatives");
  box.hidden = alts.length < 2;
  $("choice-status").textContent = "";
  const tbody = $("alternatives-table").tBodies[0];
  tbody.replaceChildren(...alts.map((a, k) => {
    const r = a.receipt || a.doc.receipt;
    const id = `alt-${a.index}`;
    const radio = el("input", { type: "radio", name: "alternative", id, value: a.index });
    radio.checked = a.index === chosen;
    const rank = r.alternative ? `rank ${r.alternative.rank} of ${r.alternative.of}` : "";
    const label = el("label", { for: id },
      el("span", { class: "swatch", style: `background: ${rgb(ALTERNATIVE_RGB[k % ALTERNATIVE_RGB.length])}` }),
      ` alternative ${a.index}${a.index === chosen ? " (chosen)" : ""}`);
    label.title = rank;
    const igrc = r.ground_risk ? String(r.ground_risk.igrc ?? "beyond SORA") : "-";
    return el("tr", { "data-alternative": a.index }, el("td", {}, radio, label),
      el("td", { class: "num", text: fmt(r.route.cost, 0) }),
      el("td", { class: "num", text: `${fmt(r.route.length_m, 0)} m` }),
      el("td", { class: "num", text: `${fmt(r.detour_pct, 1)} %` }),
      el("td", { class: "num", text: igrc }));
  }));
}

async function choose(event) {
  event.preventDefault();
  const picked = document.querySelector("input[name=alternative]:checked");
  if (!picked) return;
  const out = $("choice-status");
  out.classList.remove("error");
  try {
    await postJson(`/v1/missions/${missionId}/choice`, { alternative: Number(picked.value) });
    const view = await getJson(`/v1/missions/${missionId}`);
    await drawRoute(view);
    $("choice-status").textContent = `Alternative ${view.chosen} is the route to fly; the files below are its.`;
  } catch (err) {
    out.textContent = `Not chosen: ${err.message}`;
    out.classList.add("error");
  }
}

export function showRoute(id) {
  hideRoute();
  missionId = id;
  $("h-route").textContent = `Route of mission ${id}`;
  $("route-map").replaceChildren();
  $("receipt").tBodies[0].replaceChildren();
  $("downloads").replaceChildren();
  for (const sec of ["route-alternatives", "receipt-ground-risk", "receipt-obstacles", "receipt-zones"]) {
    $(sec).hidden = true;
  }
  $("replay-form-status").textContent = "";
  status("Loading ...");
  stop = poll(async () => {
    const view = await getJson(`/v1/missions/${id}`);
    $("route-progress").value = view.status === "finished" ? 1 : view.progress;
    if (view.status === "failed") {
      status(`Mission failed: ${view.error}`, true);
      return true;
    }
    if (view.status !== "finished") {
      status(`Mission ${view.status}: ${view.stage || ""} ${Math.round(100 * view.progress)} %`);
      return false;
    }
    await drawRoute(view);
    status(`Mission finished: ${view.receipt.route.waypoints} waypoints, ` +
      `${fmt(view.receipt.route.length_m, 0)} m.`);
    return true;
  }, 500, (err) => status(err.message, true));
}

export function hideRoute() {
  if (stop) stop();
  stop = null;
}

async function submitReplays(event) {
  event.preventDefault();
  const file = $("replay-tracks").files[0];
  const dataset = $("replay-dataset").value.trim();
  const out = $("replay-form-status");
  if (!file === !dataset) {
    out.textContent = "Choose a tracks file or name a dataset (one of the two).";
    out.classList.add("error");
    return;
  }
  out.classList.remove("error");
  out.textContent = "Submitting ...";
  try {
    const ids = [];
    for (const strategy of ["straight", "static", "dynamic"]) {
      const form = new FormData();
      form.set("strategy", strategy);
      if (file) form.set("tracks", file, file.name); else form.set("dataset", dataset);
      if ($("replay-speed").value !== "") form.set("speed_mps", $("replay-speed").value);
      const r = await request(`/v1/missions/${missionId}/replays`, { method: "POST", body: form });
      ids.push((await r.json()).replay_id);
    }
    location.hash = `#/replays/${ids.join(",")}`;
  } catch (err) {
    out.textContent = `Not accepted: ${err.message}`;
    out.classList.add("error");
  }
}

export function initRoute() {
  $("replay-form").addEventListener("submit", submitReplays);
  $("choice-form").addEventListener("submit", choose);
  layers = new Layers("route", "route-map");
}

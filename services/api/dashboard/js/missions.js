// The missions view: the area's map (click start and goal), the mission form, batches from
// a CSV file with per-line errors, and the live list of missions and batches.

import { ApiError, getJson, postJson } from "./api.js";
import { drawBase, eventPixel, loadMap, svgEl, toLatLon, toPixel, unit } from "./mapview.js";
import { $, el, poll, progressBar, when } from "./util.js";

const STATUSES = ["queued", "running", "finished", "failed"];
const BATCHES = "saferoute.batches";
const MAX_ROWS = 200; // a batch may hold thousands: the list shows the first ones
const area = { bbox: null, gsd: null, map: null, overlay: null };
let stopList = null;

function areaRequest() {
  const f = $("area-form");
  const num = (name) => Number(f.elements[name].value);
  const bbox = { south: num("south"), west: num("west"), north: num("north"), east: num("east") };
  return { bbox, gsd_m: num("gsd") };
}

function status(id, text, isError = false) {
  const p = $(id);
  p.textContent = text;
  p.classList.toggle("error", isError);
}

async function loadArea(event) {
  if (event) event.preventDefault();
  const req = areaRequest();
  status("area-status", "Building the map ...");
  try {
    const accepted = await postJson("/v1/maps", req);
    let view;
    for (;;) {
      view = await getJson(`/v1/maps/${accepted.map_id}`);
      if (view.status === "finished" || view.status === "failed") break;
      const pc = Math.round(100 * view.progress);
      status("area-status", `Map ${view.status}: ${view.stage || ""} ${pc} %`);
      await new Promise((r) => setTimeout(r, 500));
    }
    if (view.status === "failed") throw new Error(`the map failed: ${view.error}`);
    const map = await loadMap(accepted.map_id);
    Object.assign(area, { bbox: req.bbox, gsd: req.gsd_m, map });
    area.overlay = drawBase($("plan-map"), map);
    $("plan-map").dataset.mapId = accepted.map_id;
    drawMarkers();
    const g = map.georef;
    status("area-status",
      `Map ready: ${g.width} x ${g.height} px at ${g.gsd_m} m/px. Click the start, then the goal.`);
  } catch (err) {
    status("area-status", `Could not load the map: ${err.message}`, true);
  }
}

function point(prefix) {
  const lat = $(`${prefix}-lat`).value, lon = $(`${prefix}-lon`).value;
  return lat === "" || lon === "" ? null : [Number(lat), Number(lon)];
}

function drawMarkers() {
  if (!area.map) return;
  const g = area.map.georef, u = unit(g);
  area.overlay.replaceChildren();
  const s = point("start"), t = point("goal");
  if (s && t) {
    const [c0, r0] = toPixel(g, ...s), [c1, r1] = toPixel(g, ...t);
    svgEl("line", {
      x1: c0, y1: r0, x2: c1, y2: r1, stroke: "#111", "stroke-width": 2,
      "stroke-dasharray": "8 6", "vector-effect": "non-scaling-stroke", class: "straight",
    }, area.overlay);
  }
  for (const [p, name, fill] of [[s, "start", "#fff"], [t, "goal", "#000"]]) {
    if (!p) continue;
    const [c, r] = toPixel(g, ...p);
    svgEl("circle", {
      cx: c, cy: r, r: 4 * u, fill, stroke: fill === "#fff" ? "#000" : "#fff",
      "stroke-width": 2, "vector-effect": "non-scaling-stroke", class: `marker-${name}`,
    }, area.overlay);
  }
}

function onMapClick(event) {
  if (!area.map) return;
  const [col, row] = eventPixel($("plan-map"), event);
  const [lat, lon] = toLatLon(area.map.georef, col, row);
  const which = $("pick-goal").checked ? "goal" : "start";
  $(`${which}-lat`).value = lat.toFixed(6);
  $(`${which}-lon`).value = lon.toFixed(6);
  $(which === "start" ? "pick-goal" : "pick-start").checked = true;
  status("mission-status", `${which} set to ${lat.toFixed(6)}, ${lon.toFixed(6)}`);
  drawMarkers();
}

function missionBody(start, goal, altitude, speed) {
  const body = { start: { lat: start[0], lon: start[1] }, goal: { lat: goal[0], lon: goal[1] } };
  if (altitude !== null) body.altitude_m = altitude;
  if (speed !== null) body.speed_mps = speed;
  if (area.bbox) { body.bbox = area.bbox; body.gsd_m = area.gsd; }
  return body;
}

async function submitMission(event) {
  event.preventDefault();
  const s = point("start"), t = point("goal");
  const alt = $("altitude").value === "" ? null : Number($("altitude").value);
  const speed = $("speed").value === "" ? null : Number($("speed").value);
  try {
    const accepted = await postJson("/v1/missions", missionBody(s, t, alt, speed));
    status("mission-status", `Mission ${accepted.mission_id} ${accepted.status}`);
    location.hash = `#/missions/${accepted.mission_id}`;
  } catch (err) {
    status("mission-status", `Not accepted: ${err.message}`, true);
  }
}

// ------------------------------------------------------------------ batches from CSV

const COLUMNS = ["start_lat", "start_lon", "goal_lat", "goal_lon"];
const OPTIONAL = ["altitude_m", "speed_mps"];

// -> {rows: [{line, body}], errors: [{line, message}]}; a line is the file's line number
export function parseCsv(text) {
  const lines = text.replace(/^\uFEFF/, "").split(/\r?\n/); // a BOM from spreadsheets
  const header = (lines[0] || "").split(",").map((h) => h.trim().toLowerCase());
  const missing = COLUMNS.filter((c) => !header.includes(c));
  if (missing.length) {
    return {
      rows: [],
      errors: [{
        line: 1,
        message: `the header lacks ${missing.join(", ")}; expected ` +
          `${COLUMNS.join(",")}[,${OPTIONAL.join(",")}]`,
      }],
    };
  }
  const unknown = header.filter((h) => !COLUMNS.includes(h) && !OPTIONAL.includes(h));
  const rows = [], errors = [];
  if (unknown.length) {
    errors.push({ line: 1, message: `unknown column(s) ${unknown.join(", ")} (ignored)` });
  }
  lines.slice(1).forEach((raw, i) => {
    const line = i + 2;
    if (!raw.trim()) return;
    const cells = raw.split(",").map((c) => c.trim());
    if (cells.length !== header.length) {
      errors.push({ line, message: `${cells.length} fields, the header has ${header.length}` });
      return;
    }
    const v = {};
    const bad = [];
    header.forEach((h, k) => {
      if (!COLUMNS.includes(h) && !OPTIONAL.includes(h)) return;
      if (cells[k] === "" && OPTIONAL.includes(h)) return;
      const n = Number(cells[k]);
      if (cells[k] === "" || !Number.isFinite(n)) bad.push(`${h} '${cells[k]}' is not a number`);
      else v[h] = n;
    });
    if (bad.length) { errors.push({ line, message: bad.join("; ") }); return; }
    const body = missionBody([v.start_lat, v.start_lon], [v.goal_lat, v.goal_lon],
      v.altitude_m ?? null, v.speed_mps ?? null);
    rows.push({ line, body });
  });
  return { rows, errors };
}

function showBatchErrors(summary, errors) {
  const box = $("batch-result");
  box.replaceChildren(el("p", { class: errors.length ? "status error" : "status", text: summary }));
  if (!errors.length) return;
  const tbody = el("tbody");
  for (const e of errors) {
    tbody.append(el("tr", {}, el("td", { class: "num", text: e.line }),
      el("td", { text: e.message })));
  }
  box.append(el("table", { id: "batch-errors" },
    el("caption", { text: "Lines not submitted" }),
    el("thead", {}, el("tr", {}, el("th", { scope: "col", text: "Line" }),
      el("th", { scope: "col", text: "Error" }))),
    tbody));
}

// The server's 422 names each bad mission as body.missions.<i>....: back to file lines.
function serverErrors(err, rows) {
  if (!(err instanceof ApiError) || !Array.isArray(err.detail)) return null;
  return err.detail.map((d) => {
    const loc = d.loc || [];
    const i = loc[0] === "body" && loc[1] === "missions" ? Number(loc[2]) : NaN;
    const where = loc.slice(3).join(".");
    return Number.isInteger(i) && rows[i]
      ? { line: rows[i].line, message: `${where ? where + ": " : ""}${d.msg}` }
      : { line: "-", message: `${loc.join(".")}: ${d.msg}` };
  });
}

async function submitBatch(event) {
  event.preventDefault();
  const file = $("batch-file").files[0];
  if (!file) return;
  const { rows, errors } = parseCsv(await file.text());
  if (!rows.length) {
    showBatchErrors(`Nothing to submit from ${file.name}.`, errors);
    return;
  }
  try {
    const accepted = await postJson("/v1/batches", { missions: rows.map((r) => r.body) });
    const refused = errors.filter((e) => e.line !== 1).length;
    showBatchErrors(
      `Batch ${accepted.batch_id} accepted: ${rows.length} missions (${accepted.created} new)` +
      (refused ? `; ${refused} line(s) not submitted:` : "."), errors);
    rememberBatch(accepted.batch_id);
    $("filter-batch").value = accepted.batch_id;
    refreshList();
  } catch (err) {
    const perLine = serverErrors(err, rows);
    showBatchErrors(
      `The service refused the batch, nothing was submitted: ${perLine ? "" : err.message}`,
      [...errors, ...(perLine || [])]);
  }
}

function sessionBatches() {
  return JSON.parse(sessionStorage.getItem(BATCHES) || "[]");
}

function rememberBatch(id) {
  const ids = sessionBatches().filter((b) => b !== id);
  ids.unshift(id);
  sessionStorage.setItem(BATCHES, JSON.stringify(ids.slice(0, 20)));
  fillBatchFilter();
}

function fillBatchFilter() {
  const select = $("filter-batch"), keep = select.value;
  select.replaceChildren(el("option", { value: "", text: "all missions" }));
  for (const id of sessionBatches()) select.append(el("option", { value: id, text: id }));
  select.value = keep;
}

// ------------------------------------------------------------------ the live lists

// Rows are updated in place (keyed by id) so that keyboard focus survives each refresh.
function syncRows(tbody, items, key, build, update) {
  const have = new Map([...tbody.rows].map((tr) => [tr.dataset.key, tr]));
  const wanted = items.map((item) => {
    let tr = have.get(item[key]);
    if (!tr) { tr = build(item); tr.dataset.key = item[key]; }
    update(tr, item);
    return tr;
  });
  for (const [k, tr] of have) if (!items.some((i) => i[key] === k)) tr.remove();
  const order = [...tbody.rows];
  if (wanted.some((tr, i) => order[i] !== tr)) wanted.forEach((tr) => tbody.append(tr));
}

function missionRow(m) {
  const link = el("a", { href: `#/missions/${m.mission_id}`, text: m.mission_id.slice(0, 16) });
  link.setAttribute("aria-label", `mission ${m.mission_id}`);
  return el("tr", {}, el("td", {}, link), el("td", { class: "st" }),
    el("td", {}, progressBar(0, `progress of ${m.mission_id}`)),
    el("td", { class: "stage" }), el("td", { class: "when" }));
}

function updateMission(tr, m) {
  const st = tr.querySelector(".st");
  st.textContent = m.status + (m.error ? `: ${m.error}` : "");
  st.className = `st status-${m.status}`;
  tr.querySelector("progress").value = m.status === "finished" ? 1 : m.progress;
  tr.querySelector(".stage").textContent = m.stage || "";
  tr.querySelector(".when").textContent = when(m.created_at);
}

function batchRow(b) {
  const choose = el("button", { type: "button", text: b.batch_id.slice(0, 16) });
  choose.setAttribute("aria-label", `show the missions of batch ${b.batch_id}`);
  choose.addEventListener("click", () => { $("filter-batch").value = b.batch_id; refreshList(); });
  return el("tr", {}, el("td", {}, choose), el("td", { class: "num total" }),
    el("td", {}, progressBar(0, `progress of batch ${b.batch_id}`)), el("td", { class: "counts" }));
}

function updateBatch(tr, b) {
  tr.querySelector(".total").textContent = b.total;
  tr.querySelector("progress").value = b.progress;
  tr.querySelector(".counts").textContent = STATUSES
    .filter((s) => b.counts[s]).map((s) => `${b.counts[s]} ${s}`).join(", ");
}

let listStep = null;
function refreshList() { if (listStep) listStep(); }

async function step() {
  const wanted = $("filter-status").value, batch = $("filter-batch").value;
  let items, total = null;
  if (batch) {
    // the batch's own counts are one read; its missions come a page at a time
    const b = await getJson(`/v1/batches/${batch}?missions=${MAX_ROWS}`);
    items = b.missions.filter((m) => !wanted || m.status === wanted);
    if (!wanted && b.total > items.length) total = b.total;
  } else {
    const q = new URLSearchParams({ limit: 50 });
    if (wanted) q.set("status", wanted);
    items = (await getJson(`/v1/missions?${q}`)).items;
  }
  const shown = items.slice(0, MAX_ROWS);
  syncRows($("missions-table").tBodies[0], shown, "mission_id", missionRow, updateMission);
  $("missions-empty").hidden = items.length > 0;
  total = total ?? items.length;
  $("list-status").textContent = total > shown.length
    ? `Showing ${shown.length} of ${total} missions.` : "";
  const batches = await Promise.all(sessionBatches().map(
    (id) => getJson(`/v1/batches/${id}`).catch(() => null)));
  syncRows($("batches-table").tBodies[0], batches.filter(Boolean), "batch_id", batchRow,
    updateBatch);
  return false;
}

export function showMissions() {
  if (stopList) return;
  listStep = step;
  stopList = poll(step, 1000, (err) => {
    $("list-status").textContent = `Could not refresh the list: ${err.message}`;
  });
}

export function hideMissions() {
  if (stopList) stopList();
  stopList = null;
}

export function initMissions() {
  $("area-form").addEventListener("submit", loadArea);
  $("plan-map").addEventListener("click", onMapClick);
  for (const id of ["start-lat", "start-lon", "goal-lat", "goal-lon"]) {
    $(id).addEventListener("change", drawMarkers);
  }
  $("mission-form").addEventListener("submit", submitMission);
  $("batch-form").addEventListener("submit", submitBatch);
  $("filter-status").addEventListener("change", refreshList);
  $("filter-batch").addEventListener("change", refreshList);
  fillBatchFilter();
  loadArea();
}

export { loadArea };

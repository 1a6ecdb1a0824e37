// The replay view: the three strategies flown through the same traffic. Their progress,
// their metrics and the objects-vs-distance chart side by side, and an animation of one
// flight (UAV, camera footprint, danger square, objects and motion vectors, replans).

import { getJson } from "./api.js";
import { loadMap, svgEl, toPixel } from "./mapview.js";
import { $, el, fmt, poll, progressBar } from "./util.js";

const STRATEGIES = ["straight", "static", "dynamic"];
const COLOURS = { straight: "#333", static: "rgb(30 90 255)", dynamic: "rgb(225 110 0)" };
const METRICS = [
  ["C_g (sum of exp(-distance))", "cg", (v) => (v < 0.01 && v > 0 ? v.toExponential(2) : fmt(v, 3))],
  ["objects seen (object x frame)", "objects_seen", (v) => fmt(v, 0)],
  ["distinct objects seen", "distinct_objects", (v) => fmt(v, 0)],
  ["closest object [m]", "min_distance_m", (v) => fmt(v, 1)],
  ["time with an object < 5 m [s]", "time_within_5m_s", (v) => fmt(v, 1)],
  ["time with an object < 10 m [s]", "time_within_10m_s", (v) => fmt(v, 1)],
  ["objects in the danger square", "objects_in_danger_area", (v) => fmt(v, 0)],
  ["path length [m]", "path_length_m", (v) => fmt(v, 0)],
  ["detour vs straight [%]", "detour_pct", (v) => fmt(v, 1)],
  ["replans", "replans", (v) => fmt(v, 0)],
  ["replan time median / p95 [ms]", null,
    (m) => (m.replans ? `${fmt(m.replan_time_median_ms, 1)} / ${fmt(m.replan_time_p95_ms, 1)}` : "-")],
  ["flight time [s]", "flight_time_s", (v) => fmt(v, 1)],
];

const state = {
  ids: [], replays: {}, logs: {}, map: null, shown: "dynamic", index: 0, playing: false,
  last: null, mission: null,
};
let stop = null;

function progressList() {
  $("replay-progress").replaceChildren(...state.ids.map((id) => {
    const r = state.replays[id];
    const name = r ? r.request.strategy : id;
    const stage = r && !["finished", "failed"].includes(r.status) && r.stage ? `, ${r.stage}` : "";
    const text = r ? `${name}: ${r.status}${stage}${r.error ? ` (${r.error})` : ""}` : id;
    return el("li", {}, progressBar(r ? r.progress : 0, `progress of the ${name} replay`),
      " ", el("span", { class: `status-${r ? r.status : ""}`, text }));
  }));
}

function byStrategy() {
  const out = {};
  for (const id of state.ids) {
    const r = state.replays[id];
    if (r && r.status === "finished") out[r.request.strategy] = r;
  }
  return out;
}

function metricsTable(done) {
  $("replay-metrics").tBodies[0].replaceChildren(...METRICS.map(([label, key, f]) => el("tr", {},
    el("th", { scope: "row", text: label }),
    ...STRATEGIES.map((s) => {
      const m = done[s] && done[s].metrics;
      const text = !m ? "-" : key === null ? f(m) : f(m[key]);
      return el("td", { class: "num", text });
    }))));
}

function chart(done) {
  const svg = $("replay-chart");
  for (const n of [...svg.children]) if (!["title", "desc"].includes(n.tagName)) n.remove();
  const W = 480, H = 260, left = 48, bottom = 36, top = 28, plotW = W - left - 10;
  const hists = STRATEGIES.map((s) => (done[s] ? done[s].metrics.histogram_0_10m : null));
  const max = Math.max(1, ...hists.flat().filter((v) => v !== null));
  const y = (v) => top + (H - top - bottom) * (1 - v / max);
  svgEl("line", { x1: left, y1: y(0), x2: W - 10, y2: y(0), stroke: "#444" }, svg);
  svgEl("line", { x1: left, y1: top, x2: left, y2: y(0), stroke: "#444" }, svg);
  const step = Math.max(1, Math.ceil(max / 4));
  for (let v = 0; v <= max; v += step) {
    const t = svgEl("text", { x: left - 4, y: y(v) + 4, "text-anchor": "end", "font-size": 11 }, svg);
    t.textContent = fmt(v, 0);
  }
  const bin = plotW / 10, bar = (bin - 6) / 3;
  for (let b = 0; b < 10; b += 1) {
    const t = svgEl("text", {
      x: left + b * bin + bin / 2, y: H - bottom + 14, "text-anchor": "middle", "font-size": 11,
    }, svg);
    t.textContent = `${b}-${b + 1}`;
    STRATEGIES.forEach((s, k) => {
      if (!hists[k]) return;
      const v = hists[k][b];
      svgEl("rect", {
        x: left + b * bin + 3 + k * bar, y: y(v), width: bar - 1, height: y(0) - y(v),
        fill: COLOURS[s], class: `bar bar-${s}`,
      }, svg).appendChild(svgEl("title")).textContent = `${s}, ${b}-${b + 1} m: ${v}`;
    });
  }
  const axis = svgEl("text", { x: left + plotW / 2, y: H - 4, "text-anchor": "middle", "font-size": 12 }, svg);
  axis.textContent = "distance to the UAV [m]";
  STRATEGIES.forEach((s, k) => {
    svgEl("rect", { x: left + 10 + k * 110, y: 6, width: 12, height: 12, fill: COLOURS[s] }, svg);
    svgEl("text", { x: left + 26 + k * 110, y: 16, "font-size": 12 }, svg).textContent = s;
  });
  $("chart-desc").textContent = STRATEGIES.filter((s, k) => hists[k]).map((s, k) =>
    `${s}: ${hists[STRATEGIES.indexOf(s)].reduce((a, v) => a + v, 0)} objects within 10 m`).join("; ");
}

// ------------------------------------------------------------------ the animation

function prepare(log) {
  // the path in force at each frame: the last one stored at or before it
  let path = [];
  log.pathAt = log.frames.map((f) => (f.path ? (path = f.path) : path));
  log.replanAt = log.frames.map((f, i) => (f.replanned ? i : -1)).filter((i) => i >= 0);
  return log;
}

function view(canvas, g, uav, follow) {
  const n = canvas.width;
  if (follow) {
    const s = n / (160 / g.gsd_m);
    return { s, ox: n / 2 - (uav[1] + 0.5) * s, oy: n / 2 - (uav[0] + 0.5) * s };
  }
  const s = Math.min(n / g.width, n / g.height);
  return { s, ox: (n - g.width * s) / 2, oy: (n - g.height * s) / 2 };
}

function draw() {
  const log = state.logs[state.shown];
  const canvas = $("replay-canvas");
  const ctx = canvas.getContext("2d");
  ctx.fillStyle = "#333";
  ctx.fillRect(0, 0, canvas.width, canvas.height);
  if (!log || !state.map) return;
  const g = state.map.georef;
  const i = Math.min(Math.floor(state.index), log.frames.length - 1);
  const fr = log.frames[i];
  const { s, ox, oy } = view(canvas, g, fr.uav, $("replay-follow").checked);
  const X = ([r, c]) => [ox + (c + 0.5) * s, oy + (r + 0.5) * s];
  const line = (pts, colour, width, dash = []) => {
    if (pts.length < 2) return;
    ctx.beginPath();
    ctx.setLineDash(dash);
    ctx.strokeStyle = colour;
    ctx.lineWidth = width;
    pts.forEach((p, k) => { const [x, y] = X(p); if (k) ctx.lineTo(x, y); else ctx.moveTo(x, y); });
    ctx.stroke();
    ctx.setLineDash([]);
  };
  const ring = (pts, colour, width) => line([...pts, pts[0]], colour, width);
  const dot = (p, radius, fill, stroke) => {
    const [x, y] = X(p);
    ctx.beginPath();
    ctx.arc(x, y, radius, 0, 2 * Math.PI);
    if (fill) { ctx.fillStyle = fill; ctx.fill(); }
    if (stroke) { ctx.strokeStyle = stroke; ctx.lineWidth = 2; ctx.stroke(); }
  };
  ctx.fillStyle = `rgb(${g.base_rgb.join(" ")})`;
  ctx.fillRect(ox, oy, g.width * s, g.height * s);
  ctx.imageSmoothingEnabled = false;
  ctx.drawImage(state.map.bitmap, ox, oy, g.width * s, g.height * s);
  const req = state.mission.request;
  const a = toPixel(g, req.start.lat, req.start.lon), b = toPixel(g, req.goal.lat, req.goal.lon);
  line([[a[1], a[0]], [b[1], b[0]]], "#111", 2, [8, 6]);
  line(log.pathAt[i], "rgb(30 90 255)", 3);
  line(log.frames.slice(0, i + 1).map((f) => f.uav), "rgb(0 20 110)", 2);
  ring(fr.danger, "rgb(255 200 0)", 2);
  ring(fr.fov, "#fff", 2);
  for (const [r, c, sigma, hit] of fr.blobs) {
    dot([r, c], Math.max(3, sigma * s), null, hit ? "rgb(255 0 255)" : "rgb(255 140 0)");
  }
  for (const [r, c, vr, vc, seen] of fr.objects) {
    const colour = seen ? "rgb(255 255 0)" : "rgb(200 200 200)";
    line([[r, c], [r + 5 * vr, c + 5 * vc]], colour, 1.5); // where it will be in 5 s
    dot([r, c], 5, colour, "#000");
  }
  for (const k of log.replanAt) {
    if (k > i) break;
    dot(log.frames[k].uav, 3, "rgb(255 0 255)");
  }
  dot(fr.uav, 7, "#000", "#fff");
  const recent = log.replanAt.some((k) => k <= i && i - k < 4);
  ctx.font = "16px system-ui, sans-serif";
  ctx.fillStyle = "#fff";
  ctx.fillText(`${state.shown}  t = ${fr.t_s.toFixed(1)} s${recent ? "  replanned" : ""}`, 10, 22);
  $("replay-time").max = String(log.frames.length - 1);
  $("replay-time").value = String(i);
  const clock = `t = ${(fr.t_s - log.frames[0].t_s).toFixed(1)} s, frame ${i + 1} of ${log.frames.length}`;
  $("replay-clock").textContent = clock;
  $("replay-time").setAttribute("aria-valuetext", clock);
  if (fr.replanned) {
    $("replay-event").textContent = `${state.shown}: replanned at ${fr.t_s.toFixed(1)} s`;
  }
}

function tick(now) {
  if (!state.playing) return;
  const log = state.logs[state.shown];
  if (state.last !== null && log) {
    const fps = log.frames.length > 1 ? 1 / (log.frames[1].t_s - log.frames[0].t_s) : 2;
    state.index += ((now - state.last) / 1000) * fps * Number($("replay-rate").value);
    if (state.index >= log.frames.length - 1) {
      state.index = log.frames.length - 1;
      setPlaying(false);
    }
  }
  state.last = now;
  draw();
  if (state.playing) requestAnimationFrame(tick);
}

function setPlaying(on) {
  const log = state.logs[state.shown];
  if (on && log && state.index >= log.frames.length - 1) state.index = 0;
  state.playing = on && !!log;
  state.last = null;
  $("play").textContent = state.playing ? "Pause" : "Play";
  $("play").setAttribute("aria-pressed", String(state.playing));
  if (state.playing) requestAnimationFrame(tick);
}

async function loadFlights(done) {
  const first = Object.values(done)[0];
  state.mission = await getJson(`/v1/missions/${first.mission_id}`);
  $("replay-back").href = `#/missions/${first.mission_id}`;
  state.map = await loadMap(state.mission.map_id);
  for (const [s, r] of Object.entries(done)) {
    state.logs[s] = prepare(await getJson(`/v1/replays/${r.replay_id}/frames`));
  }
  if (!state.logs[state.shown]) state.shown = Object.keys(state.logs)[0];
  $(`shown-${state.shown}`).checked = true;
  state.index = 0;
  draw();
}

export function showReplay(ids) {
  hideReplay();
  Object.assign(state, { ids, replays: {}, logs: {}, map: null, index: 0, mission: null });
  $("replay-event").textContent = "";
  metricsTable({});
  chart({});
  draw();
  stop = poll(async () => {
    await Promise.all(ids.map(async (id) => { state.replays[id] = await getJson(`/v1/replays/${id}`); }));
    progressList();
    if (!ids.every((id) => ["finished", "failed"].includes(state.replays[id].status))) return false;
    const done = byStrategy();
    metricsTable(done);
    chart(done);
    if (Object.keys(done).length) await loadFlights(done);
    return true;
  }, 700, (err) => { $("replay-event").textContent = err.message; });
}

export function hideReplay() {
  if (stop) stop();
  stop = null;
  setPlaying(false);
}

export function initReplay() {
  $("play").addEventListener("click", () => setPlaying(!state.playing));
  $("replay-time").addEventListener("input", (e) => { state.index = Number(e.target.value); draw(); });
  $("replay-follow").addEventListener("change", draw);
  for (const s of STRATEGIES) {
    $(`shown-${s}`).addEventListener("change", () => {
      state.shown = s;
      $("replay-event").textContent = "";
      const log = state.logs[s];
      if (log) state.index = Math.min(state.index, log.frames.length - 1);
      draw();
    });
  }
}

// UAS zones over a map: polygons in map pixels, coloured by restriction (the colours of the
// PNG preview, saferoute.export.preview.ZONE_RGB), outlined dashed when advisory (drawn from
// OpenStreetMap, not from an authority), labelled with id, name and restriction. Zone sets
// come from /v1/zones/<id> (uploaded ED-269 / ED-318 files).

import { getJson, request } from "./api.js";
import { svgEl, toPixel, unit } from "./mapview.js";

export const ZONE_RGB = {
  PROHIBITED: [150, 0, 170],
  REQ_AUTHORISATION: [255, 128, 0],
  CONDITIONAL: [230, 200, 0],
  NO_RESTRICTION: [0, 160, 210],
};
const ZONE_ALPHA = 0.35;
const sets = new Map(); // zone set id -> Promise of its view (summary + features)

export function zoneSet(id) {
  if (!sets.has(id)) {
    const p = getJson(`/v1/zones/${id}`);
    p.catch(() => sets.delete(id));
    sets.set(id, p);
  }
  return sets.get(id);
}

// POST a zone file (ED-269 JSON or ED-318 GeoJSON) -> {zone_set_id, summary}
export async function uploadZones(file) {
  const form = new FormData();
  form.set("file", file, file.name);
  return (await request("/v1/zones", { method: "POST", body: form })).json();
}

function rings(geometry) {
  if (!geometry) return [];
  if (geometry.type === "Polygon") return [geometry.coordinates];
  if (geometry.type === "MultiPolygon") return geometry.coordinates;
  if (geometry.type === "GeometryCollection") return geometry.geometries.flatMap(rings);
  return [];
}

// The polygons of `geometry` in pixels, or null when they all lie off the map.
function pixelPolygons(georef, geometry) {
  const polys = rings(geometry).map((poly) => poly.map((ring) => ring.map(
    ([lon, lat]) => toPixel(georef, lat, lon))));
  const pts = polys.flat(2);
  if (!pts.length) return null;
  const cs = pts.map((p) => p[0]), rs = pts.map((p) => p[1]);
  const off = Math.max(...cs) < -0.5 || Math.min(...cs) > georef.width - 0.5 ||
    Math.max(...rs) < -0.5 || Math.min(...rs) > georef.height - 0.5;
  return off ? null : polys;
}

// The label's place: the centre of the largest exterior ring's box, kept on the map.
function labelAt(georef, polys) {
  let best = null, area = -1;
  for (const poly of polys) {
    const cs = poly[0].map((p) => p[0]), rs = poly[0].map((p) => p[1]);
    const box = [Math.min(...cs), Math.min(...rs), Math.max(...cs), Math.max(...rs)];
    const a = (box[2] - box[0]) * (box[3] - box[1]);
    if (a > area) { area = a; best = box; }
  }
  const clamp = (v, hi) => Math.min(Math.max(v, 0), hi);
  return [clamp((best[0] + best[2]) / 2, georef.width - 1),
    clamp((best[1] + best[3]) / 2, georef.height - 1)];
}

export function zoneLabel(p) {
  return `${p.id} ${p.name || ""} · ${p.restriction}${p.advisory ? " (advisory)" : ""}`
    .replace(/\s+/g, " ");
}

// Draw the zone features (GeoJSON) into `parent`; returns how many lie on the map.
export function drawZones(parent, georef, features) {
  const u = unit(georef);
  const group = svgEl("g", { class: "zones" }, parent);
  const labels = [];
  let shown = 0;
  for (const f of features) {
    const p = f.properties || {};
    const rgb = ZONE_RGB[p.restriction];
    const polys = rgb && pixelPolygons(georef, f.geometry);
    if (!polys) continue;
    shown += 1;
    const d = polys.flat().map((ring) => "M" + ring.map(([c, r]) =>
      `${c.toFixed(2)},${r.toFixed(2)}`).join("L") + "Z").join("");
    const colour = `rgb(${rgb.join(" ")})`;
    const path = svgEl("path", {
      d, fill: colour, "fill-opacity": ZONE_ALPHA, "fill-rule": "evenodd", stroke: colour,
      "stroke-width": 2, "vector-effect": "non-scaling-stroke",
      class: `zone zone-${p.restriction}${p.advisory ? " advisory" : ""}`,
      "data-zone-id": p.id,
    }, group);
    if (p.advisory) path.setAttribute("stroke-dasharray", "6 4");
    svgEl("title", {}, path).textContent = zoneLabel(p);
    const [c, r] = labelAt(georef, polys);
    labels.push([c, r, colour, p]);
  }
  for (const [c, r, colour, p] of labels) { // labels above every fill
    const t = svgEl("text", {
      x: c, y: r, fill: colour, "font-size": 7 * u, "text-anchor": "middle",
      "dominant-baseline": "middle", stroke: "#fff", "stroke-width": 2 * u,
      "paint-order": "stroke", class: "zone-label", "data-zone-id": p.id,
    }, group);
    t.textContent = zoneLabel(p);
  }
  return shown;
}

// The features of several zone sets, fetched once each.
export async function zoneFeatures(ids) {
  const views = await Promise.all((ids || []).map(zoneSet));
  return views.flatMap((v) => (v.features && v.features.features) || []);
}

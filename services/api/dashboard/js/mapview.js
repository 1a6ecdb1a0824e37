// A map drawn in its own pixels: an SVG whose viewBox is the map's (col, row) plane (pixel
// centres at integers), a grey base, the weight layer from /weights.png, and affine
// conversions between (lon, lat) and pixels from /georef.

import { getBlob, getJson } from "./api.js";

const SVG = "http://www.w3.org/2000/svg";
const maps = new Map(); // map id -> Promise of {georef, imageUrl, bitmap}

export function svgEl(tag, attrs = {}, parent = null) {
  const el = document.createElementNS(SVG, tag);
  for (const [k, v] of Object.entries(attrs)) el.setAttribute(k, String(v));
  if (parent) parent.appendChild(el);
  return el;
}

export function loadMap(mapId) {
  if (!maps.has(mapId)) {
    const p = (async () => {
      const georef = await getJson(`/v1/maps/${mapId}/georef`);
      const blob = await getBlob(`/v1/maps/${mapId}/weights.png`);
      const bitmap = await createImageBitmap(blob);
      return { georef, imageUrl: URL.createObjectURL(blob), bitmap };
    })();
    p.catch(() => maps.delete(mapId)); // let a later call try again
    maps.set(mapId, p);
  }
  return maps.get(mapId);
}

export function toPixel(georef, lat, lon) {
  const [a, b, c, d, e, f] = georef.to_pixel;
  return [a * lon + b * lat + c, d * lon + e * lat + f]; // [col, row]
}

export function toLatLon(georef, col, row) {
  const [a, b, c, d, e, f] = georef.to_lonlat;
  return [d * col + e * row + f, a * col + b * row + c]; // [lat, lon]
}

// Draw the base map into `svg` (emptied first); returns the group to draw on.
export function drawBase(svg, map) {
  const { width, height, base_rgb: rgb } = map.georef;
  svg.replaceChildren();
  svg.setAttribute("viewBox", `-0.5 -0.5 ${width} ${height}`);
  svg.style.aspectRatio = `${width} / ${height}`;
  svg.dataset.width = width;
  svg.dataset.height = height;
  svgEl("rect", { x: -0.5, y: -0.5, width, height, fill: `rgb(${rgb.join(" ")})` }, svg);
  svgEl("image", {
    href: map.imageUrl, x: -0.5, y: -0.5, width, height, preserveAspectRatio: "none",
  }, svg);
  return svgEl("g", { class: "overlay" }, svg);
}

// The map pixel (col, row) under a mouse event on the SVG.
export function eventPixel(svg, event) {
  const pt = new DOMPoint(event.clientX, event.clientY).matrixTransform(
    svg.getScreenCTM().inverse());
  return [pt.x, pt.y];
}

// Line widths and marker sizes in map pixels, so they look the same on every map size.
export function unit(georef) {
  return Math.max(georef.width, georef.height) / 400;
}

export function polyline(points, attrs, parent) {
  return svgEl("polyline", {
    points: points.map(([c, r]) => `${c.toFixed(2)},${r.toFixed(2)}`).join(" "),
    fill: "none", ...attrs,
  }, parent);
}

// The companion layers of a map, drawn between the weight map and the route: the obstacles
// too tall for the flight (the planner's envelope at its altitude, clearance and lateral
// margin) and the people on the ground at a local hour, as pictures in map pixels from
// /v1/maps/<id>/layers/<name>.png; legends from /v1/maps/<id>/layers (the PNG palette).

import { getBlob, getJson } from "./api.js";
import { svgEl } from "./mapview.js";
import { $, el } from "./util.js";

const DAYS = ["weekday", "saturday", "sunday"];
const pictures = new Map(); // URL -> Promise of an object URL

function picture(url) {
  if (!pictures.has(url)) {
    const p = getBlob(url).then((b) => URL.createObjectURL(b));
    p.catch(() => pictures.delete(url));
    pictures.set(url, p);
  }
  return pictures.get(url);
}

const rgba = (c) => `rgb(${c[0]} ${c[1]} ${c[2]} / ${(c[3] / 255).toFixed(2)})`;

export class Layers {
  // Controls go into the element `${prefix}-layers`; pictures into the SVG `svgId`.
  constructor(prefix, svgId) {
    this.prefix = prefix;
    this.svgId = svgId;
    this.map = null;
    this.flight = {};
    this.listing = null;
    const id = (s) => `${prefix}-${s}`;
    const hours = el("select", { id: id("hour") });
    for (let h = 0; h < 24; h++) {
      hours.append(el("option", { value: h, text: `${String(h).padStart(2, "0")}:00` }));
    }
    hours.value = "12";
    const days = el("select", { id: id("day") });
    for (const d of DAYS) days.append(el("option", { value: d, text: d }));
    this.box = $(id("layers"));
    this.box.replaceChildren(
      el("fieldset", {},
        el("legend", { text: "Layers over the map" }),
        el("input", { type: "checkbox", id: id("show-obstacles") }),
        el("label", { for: id("show-obstacles"), text: "obstacles too tall for the flight" }),
        el("input", { type: "checkbox", id: id("show-population") }),
        el("label", { for: id("show-population"), text: "people on the ground" }),
        el("label", { for: id("hour"), text: "at local hour" }), hours,
        el("label", { for: id("day"), text: "on a" }), days),
      el("ul", { id: id("legend"), class: "legend plain" }),
      el("p", { id: id("layers-status"), class: "hint", "aria-live": "polite" }));
    for (const s of ["show-obstacles", "show-population", "hour", "day"]) {
      $(id(s)).addEventListener("change", () => this.draw());
    }
    this.enable(false);
  }

  $(s) { return $(`${this.prefix}-${s}`); }

  enable(on, names = []) {
    this.$("show-obstacles").disabled = !(on && names.includes("obstacles"));
    this.$("show-population").disabled = !(on && names.includes("population"));
    const hourly = on && this.byName("population")?.hourly;
    this.$("hour").disabled = !hourly;
    this.$("day").disabled = !hourly;
  }

  byName(name) {
    return this.listing && this.listing.layers.find((l) => l.name === name);
  }

  // The flight the obstacle layer is drawn for: {altitude_m, clearance_m, lateral_m, start}
  // (start [lat, lon]); `time`: {hour, day} to preset the population's hour.
  async attach(mapId, flight, time = null) {
    this.map = mapId;
    this.flight = flight || {};
    if (time) {
      this.$("hour").value = String(time.hour);
      this.$("day").value = time.day;
    }
    try {
      this.listing = await getJson(`/v1/maps/${mapId}/layers`);
    } catch (err) {
      this.$("layers-status").textContent = `No layers: ${err.message}`;
      this.enable(false);
      return;
    }
    const names = this.listing.layers.map((l) => l.name);
    this.enable(true, names);
    const missing = ["obstacles", "population"].filter((n) => !names.includes(n));
    this.$("layers-status").textContent = missing.length
      ? `This map was built without ${missing.join(" and ")}.` : "";
    await this.draw();
  }

  setFlight(flight) {
    this.flight = { ...this.flight, ...flight };
    return this.draw();
  }

  url(name) {
    const layer = this.byName(name);
    const q = new URLSearchParams();
    if (name === "population") {
      q.set("hour", this.$("hour").value);
      q.set("day", this.$("day").value);
    } else {
      const f = this.flight;
      for (const k of ["altitude_m", "clearance_m", "lateral_m"]) {
        if (f[k] !== undefined && f[k] !== null && f[k] !== "") q.set(k, f[k]);
      }
      if (f.start) { q.set("start_lat", f.start[0]); q.set("start_lon", f.start[1]); }
    }
    return `${layer.url}?${q}`;
  }

  async draw() {
    const svg = $(this.svgId);
    const overlay = svg.querySelector("g.overlay");
    if (!this.listing || !overlay) return;
    const legend = [];
    for (const name of ["population", "obstacles"]) { // people below, obstacles above
      let img = svg.querySelector(`image.layer-${name}`);
      const wanted = this.byName(name) && this.$(`show-${name}`).checked;
      if (!wanted) { if (img) img.remove(); continue; }
      const src = this.url(name);
      if (!img) {
        const { width, height } = svg.dataset;
        img = svgEl("image", {
          class: `layer layer-${name}`, x: -0.5, y: -0.5, width, height,
          preserveAspectRatio: "none",
        });
        svg.insertBefore(img, overlay);
      }
      // keep the order population, obstacles whatever was switched on first
      if (name === "obstacles") svg.insertBefore(img, overlay);
      img.dataset.src = src;
      try {
        const href = await picture(src);
        if (img.dataset.src === src) img.setAttribute("href", href);
      } catch (err) {
        this.$("layers-status").textContent = `Could not draw ${name}: ${err.message}`;
      }
      legend.push(...this.byName(name).legend);
    }
    this.$("legend").replaceChildren(...legend.map((e) => el("li", {},
      el("span", { class: "swatch", style: `background: ${rgba(e.rgba)}` }),
      ` ${e.label}`)));
  }
}

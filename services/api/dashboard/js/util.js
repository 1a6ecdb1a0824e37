// Small shared helpers: DOM building, number formats, polling.

export const $ = (id) => document.getElementById(id);

export function el(tag, attrs = {}, ...children) {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === "class") node.className = v;
    else if (k === "text") node.textContent = v;
    else node.setAttribute(k, String(v));
  }
  for (const c of children) node.append(c);
  return node;
}

export function fmt(value, digits = 1) {
  if (value === null || value === undefined) return "-";
  return (Number(value) + 0).toLocaleString("en-US", { // + 0: no "-0.0"
    minimumFractionDigits: digits, maximumFractionDigits: digits,
  });
}

export const pct = (share) => `${fmt(100 * share, 1)} %`;

export function when(epochSeconds) {
  return epochSeconds ? new Date(epochSeconds * 1000).toLocaleTimeString() : "-";
}

// Calls `step` every `ms` until `step` returns true or stop() is called; a failed step is
// reported to `onError` and polling goes on (the service may come back).
export function poll(step, ms, onError) {
  let live = true;
  let timer = null;
  const run = async () => {
    if (!live) return;
    let done = false;
    try {
      done = await step();
    } catch (err) {
      if (onError) onError(err);
    }
    if (live && !done) timer = setTimeout(run, ms);
  };
  run();
  return () => { live = false; clearTimeout(timer); };
}

export const sleep = (ms) => new Promise((r) => setTimeout(r, ms));

export function progressBar(value, label) {
  return el("progress", { max: 1, value: value ?? 0, "aria-label": label });
}

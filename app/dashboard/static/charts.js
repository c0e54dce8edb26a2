// Inline SVG charts of the dashboard: the tank gauge, the level chart and the pump Gantt strip.
// Times are plant standard time, naive: they are handled as UTC milliseconds throughout so
// that no daylight-saving shift of the browser's zone bends a 24 h axis.

const SVG_NS = "http://www.w3.org/2000/svg";

/** The tank's limits (m): safety minimum, quality level, overflow (the tank's top). */
export const LIMITS = { safety: 3, quality: 5, overflow: 10 };
const Y_MAX = 10.5;
const HOUR = 3600 * 1000;

/** An SVG element with attributes and an optional text. */
export function svg(tag, attrs = {}, text = null) {
  const el = document.createElementNS(SVG_NS, tag);
  for (const [name, value] of Object.entries(attrs)) {
    if (value !== null && value !== undefined) el.setAttribute(name, String(value));
  }
  if (text !== null) el.textContent = text;
  return el;
}

/** Naive ISO plant time → milliseconds (read as UTC). */
export function plantMs(text) {
  const trimmed = String(text).replace(/([+-]\d\d:\d\d|Z)$/, "");
  return Date.parse(trimmed.length === 16 ? `${trimmed}:00Z` : `${trimmed}Z`);
}

const pad = (n) => String(n).padStart(2, "0");

/** "HH:MM" of a plant time in milliseconds. */
export function clock(ms) {
  const d = new Date(ms);
  return `${pad(d.getUTCHours())}:${pad(d.getUTCMinutes())}`;
}

/** "DD.MM. HH:MM" of a plant time in milliseconds. */
export function dayClock(ms) {
  const d = new Date(ms);
  return `${pad(d.getUTCDate())}.${pad(d.getUTCMonth() + 1)}. ${clock(ms)}`;
}

/** Remove an SVG's drawing, keeping its <title> and <desc>. */
function clear(el) {
  for (const child of [...el.childNodes]) {
    if (!(child.nodeName === "title" || child.nodeName === "desc")) child.remove();
  }
}

function frame(el, left, right, top, bottom) {
  const [, , width, height] = el.getAttribute("viewBox").split(/\s+/).map(Number);
  return { left, top, width: width - left - right, height: height - top - bottom, W: width, H: height };
}

function ticks(start, end) {
  const out = [];
  const step = 3 * HOUR;
  for (let t = Math.ceil(start / step) * step; t <= end + 1; t += step) out.push(t);
  return out;
}

/**
 * The level chart: limit bands, grid, axes and one path per series.
 * series: [{key, label, points: [[ms, level], ...]}]; a path's id is "series-<key>".
 */
export function drawLevelChart(el, start, end, series) {
  clear(el);
  const f = frame(el, 62, 10, 8, 22);
  const x = (t) => f.left + ((t - start) / Math.max(end - start, 1)) * f.width;
  const y = (level) => f.top + (1 - level / Y_MAX) * f.height;
  const g = svg("g", { "aria-hidden": "true" });
  el.append(g);
  g.append(svg("rect", { class: "band-safety", x: f.left, y: y(LIMITS.safety), width: f.width, height: y(0) - y(LIMITS.safety) }));
  g.append(svg("rect", { class: "band-quality", x: f.left, y: y(LIMITS.quality), width: f.width, height: y(LIMITS.safety) - y(LIMITS.quality) }));
  g.append(svg("rect", { class: "band-overflow", x: f.left, y: y(Y_MAX), width: f.width, height: y(LIMITS.overflow) - y(Y_MAX) }));
  for (let level = 0; level <= 10; level += 1) {
    if (level % 2 === 0) {
      g.append(svg("line", { class: "grid", x1: f.left, x2: f.left + f.width, y1: y(level), y2: y(level) }));
      g.append(svg("text", { x: f.left - 6, y: y(level) + 4, "text-anchor": "end" }, `${level} m`));
    }
  }
  for (const t of ticks(start, end)) {
    g.append(svg("line", { class: "grid", x1: x(t), x2: x(t), y1: f.top, y2: f.top + f.height }));
    const label = new Date(t).getUTCHours() === 0 ? dayClock(t).slice(0, 6) : clock(t);
    g.append(svg("text", { x: x(t), y: f.H - 6, "text-anchor": "middle" }, label));
  }
  for (const [name, level] of Object.entries(LIMITS)) {
    g.append(svg("line", { class: `limit ${name}`, x1: f.left, x2: f.left + f.width, y1: y(level), y2: y(level) }));
  }
  for (const [name, level] of Object.entries(LIMITS)) {
    g.append(svg("text", { x: f.left + f.width - 4, y: y(level) - 3, "text-anchor": "end", class: "limit-label" }, `${name} ${level} m`));
  }
  g.append(svg("line", { class: "axis", x1: f.left, x2: f.left, y1: f.top, y2: f.top + f.height }));
  g.append(svg("line", { class: "axis", x1: f.left, x2: f.left + f.width, y1: f.top + f.height, y2: f.top + f.height }));
  // The chosen plan last, so that it is drawn on top.
  const order = [...series].sort((a, b) => (a.key === "plan") - (b.key === "plan"));
  for (const s of order) {
    if (!s.points.length) continue;
    const d = s.points
      .map(([t, level], i) => `${i ? "L" : "M"}${x(t).toFixed(1)},${y(Math.min(level, Y_MAX)).toFixed(1)}`)
      .join("");
    el.append(svg("path", { id: `series-${s.key}`, class: `line-${s.key}`, d, "data-points": s.points.length }));
  }
}

/**
 * The Gantt strip: one row per plan, a rectangle per pump block (no rectangle for NOP).
 * rows: [{key, label, blocks: [{start, end, pump, energy_kwh}]}]
 */
export function drawGantt(el, start, end, rows) {
  clear(el);
  const f = frame(el, 62, 10, 4, 4);
  const x = (t) => f.left + ((t - start) / Math.max(end - start, 1)) * f.width;
  const rowHeight = 20;
  const gap = (f.height - rows.length * rowHeight) / Math.max(rows.length - 1, 1);
  const g = svg("g", { "aria-hidden": "true" });
  el.append(g);
  for (const t of ticks(start, end)) {
    g.append(svg("line", { class: "grid", x1: x(t), x2: x(t), y1: f.top, y2: f.top + f.height }));
  }
  rows.forEach((row, i) => {
    const top = f.top + i * (rowHeight + gap);
    const group = svg("g", { id: `gantt-${row.key}` });
    group.append(svg("rect", { class: "row-bg", x: f.left, y: top, width: f.width, height: rowHeight }));
    group.append(svg("text", { x: f.left - 6, y: top + 14, "text-anchor": "end" }, row.label));
    for (const block of row.blocks) {
      if (block.pump === "NOP") continue;
      const a = x(plantMs(block.start));
      const b = x(plantMs(block.end));
      const rect = svg("rect", { class: `block-${block.pump}`, x: a, y: top + 2, width: Math.max(b - a, 0.8), height: rowHeight - 4 });
      rect.append(svg("title", {}, `${block.pump} ${clock(plantMs(block.start))}–${clock(plantMs(block.end))}, ${Math.round(block.energy_kwh)} kWh`));
      group.append(rect);
      if (b - a > 30) {
        group.append(svg("text", { x: (a + b) / 2, y: top + 14, "text-anchor": "middle", class: "block-label" }, block.pump));
      }
    }
    el.append(group);
  });
}

/** The tank gauge: the tank 0–10 m with its limits, the level now and, if known, in an hour. */
export function drawGauge(el, level, ahead = null) {
  clear(el);
  const top = 10;
  const bottom = 222;
  const y = (m) => bottom - (m / 10) * (bottom - top);
  el.append(svg("rect", { class: "gauge-tank", x: 14, y: top, width: 30, height: bottom - top, rx: 3 }));
  if (Number.isFinite(level)) {
    const clamped = Math.max(0, Math.min(10, level));
    el.append(svg("rect", { class: "gauge-water", x: 15, y: y(clamped), width: 28, height: bottom - y(clamped), id: "gauge-water" }));
  }
  for (const [name, m] of Object.entries(LIMITS)) {
    el.append(svg("line", { class: `limit ${name}`, x1: 10, x2: 48, y1: y(m), y2: y(m) }));
    el.append(svg("text", { x: 50, y: y(m) + 4 }, `${m} m`));
  }
  if (Number.isFinite(level)) {
    const at = Math.min(Math.max(y(level) - 4, 22), bottom - 4);
    el.append(svg("text", { x: 29, y: at, "text-anchor": "middle", "font-weight": "700" }, level.toFixed(2)));
  }
  if (Number.isFinite(ahead)) {
    const m = Math.max(0, Math.min(10, ahead));
    el.append(svg("path", { d: `M13,${y(m)} l-8,-5 l0,10 z`, class: "gauge-ahead" }));
  }
}

// pumpsched operator dashboard. Every data request goes to this service's API with the key
// the operator gave (sessionStorage, or the URL fragment #key=…); the page itself holds no
// data. Charts are inline SVG (charts.js); nothing is loaded from anywhere else.

import { clock, dayClock, drawGantt, drawGauge, drawLevelChart, LIMITS, plantMs } from "./charts.js";

const KEY_STORAGE = "pumpsched.apiKey";
const PUMPS = ["NP1", "NP2", "NP3", "NP4"];
const HORIZON_HOURS = 24;
const DEMAND_STEP_MINUTES = 15;
const POLL_MS = 3000;
const NIGHT_HOURS = new Set([22, 23, 0, 1, 2, 3, 4, 5]);
const COMPARE = [
  { key: "operator", policy: "operator", label: "operator emulation" },
  { key: "optimum", policy: "optimum", label: "optimum" },
];

const $ = (id) => document.getElementById(id);
const state = {
  key: null,
  keyGen: 0,
  keyOk: false,
  planGen: 0,
  recGen: 0,
  pollTimer: null,
  pollTick: 0,
  demand: new Map(),
  demandTouched: false,
  runRows: new Map(),
  reportRows: new Map(),
  role: null,
  policies: [],
  datasets: [],
  choices: null,
};
const ROLES = ["read", "operate", "admin"];

// ------------------------------------------------------------------ small helpers
/** An HTML element with attributes (on… handlers, class, text) and children. */
function h(tag, attrs = {}, ...children) {
  const el = document.createElement(tag);
  for (const [name, value] of Object.entries(attrs)) {
    if (value === null || value === undefined || value === false) continue;
    if (name.startsWith("on")) el.addEventListener(name.slice(2), value);
    else if (name === "text") el.textContent = value;
    else el.setAttribute(name, value === true ? "" : String(value));
  }
  for (const child of children.flat()) {
    if (child !== null && child !== undefined) el.append(child);
  }
  return el;
}

function num(value, digits = 0) {
  if (value === null || value === undefined || !Number.isFinite(value)) return "—";
  return value.toLocaleString("en-US", { minimumFractionDigits: digits, maximumFractionDigits: digits });
}

const pad = (n) => String(n).padStart(2, "0");

/** The plant's UTC offset (min), as the server states it on the page (standard time, no DST). */
const PLANT_OFFSET_MIN = Number.parseInt(document.body.dataset.plantUtcOffsetMinutes, 10) || 0;

/** "UTC+01:00" for an offset in minutes. */
function zoneName(minutes) {
  const sign = minutes < 0 ? "−" : "+";
  const m = Math.abs(minutes);
  return `UTC${sign}${pad(Math.floor(m / 60))}:${pad(m % 60)}`;
}

/** Now on the plant's clock (not the browser's time zone) as a datetime-local value. */
function nowLocal() {
  const d = new Date(Date.now() + PLANT_OFFSET_MIN * 60_000);
  return `${d.getUTCFullYear()}-${pad(d.getUTCMonth() + 1)}-${pad(d.getUTCDate())}T${pad(d.getUTCHours())}:${pad(d.getUTCMinutes())}`;
}

function ago(iso) {
  if (!iso) return "—";
  const seconds = Math.max(0, Math.round((Date.now() - Date.parse(iso)) / 1000));
  if (seconds < 90) return `${seconds} s ago`;
  if (seconds < 5400) return `${Math.round(seconds / 60)} min ago`;
  return new Date(iso).toLocaleString("en-GB", { dateStyle: "short", timeStyle: "short" });
}

function showError(el, message) {
  el.textContent = message || "";
  el.hidden = !message;
}

// ------------------------------------------------------------------ the API
class ApiError extends Error {
  constructor(status, detail) {
    const what = { 0: "no answer", 401: "key refused", 403: "key's role too low", 404: "not found",
      409: "conflict", 413: "too large", 422: "invalid input" }[status] || "error";
    super(status ? `${status} (${what}): ${detail}` : detail);
    this.status = status;
    this.detail = detail;
  }
}

function detailText(detail) {
  if (Array.isArray(detail)) {
    return detail.map((e) => {
      const loc = (e.loc || []).filter((part) => part !== "body").join(".");
      return loc ? `${loc}: ${e.msg}` : e.msg;
    }).join("; ");
  }
  return typeof detail === "string" ? detail : JSON.stringify(detail);
}

/** A JSON (or, for text, HTML) answer of the API, with the key; ApiError otherwise. */
async function api(path, { method = "GET", body, text = false } = {}) {
  if (!state.key) throw new ApiError(0, "no API key: enter one at the top of the page");
  const headers = { Authorization: `Bearer ${state.key}`, Accept: text ? "text/html" : "application/json" };
  const form = body instanceof FormData; // multipart: the browser writes its Content-Type
  if (body !== undefined && !form) headers["Content-Type"] = "application/json";
  let response;
  try {
    response = await fetch(path, {
      method, headers, cache: "no-store",
      body: body === undefined ? undefined : form ? body : JSON.stringify(body),
    });
  } catch (err) {
    throw new ApiError(0, `the service does not answer (${err.message})`);
  }
  if (response.ok) return text ? response.text() : response.json();
  let detail = response.statusText || "request failed";
  try {
    detail = detailText((await response.json()).detail);
  } catch {
    // not JSON: keep the status text
  }
  const error = new ApiError(response.status, detail);
  if (response.status === 401) keyRefused(error);
  throw error;
}

// ------------------------------------------------------------------ the key
function setKeyStatus(kind, message) {
  const el = $("key-status");
  el.className = `key-status ${kind}`;
  el.textContent = message;
}

function storeKey(key) {
  try {
    if (key) sessionStorage.setItem(KEY_STORAGE, key);
    else sessionStorage.removeItem(KEY_STORAGE);
  } catch {
    // storage disabled: the key lives in this page only
  }
}

function storedKey() {
  try {
    return sessionStorage.getItem(KEY_STORAGE);
  } catch {
    return null;
  }
}

function keyRefused(error) {
  state.keyOk = false;
  stopPolling();
  setKeyStatus("refused", `Key refused: ${error.detail}. Enter a valid key.`);
}

function keyFromFragment() {
  const params = new URLSearchParams(location.hash.slice(1));
  const key = params.get("key");
  if (!key) return null;
  // Take the key out of the address bar (and out of screenshots and the history).
  history.replaceState(null, "", location.pathname + location.search);
  return key.trim();
}

async function useKey(key) {
  const gen = ++state.keyGen;
  state.key = key;
  state.keyOk = false;
  stopPolling();
  storeKey(key);
  applyRole(null);
  if (!key) {
    setKeyStatus("missing", "No API key: enter one to see the plant.");
    return;
  }
  setKeyStatus("checking", "Checking the key…");
  let policies;
  try {
    policies = await api("/v1/policies?limit=500");
  } catch (err) {
    if (gen === state.keyGen && err.status !== 401) setKeyStatus("refused", `Key not usable: ${err.message}`);
    return;
  }
  if (gen !== state.keyGen) return; // another key was given meanwhile
  let me = null;
  try {
    me = await api("/v1/me");
  } catch {
    // an older service without /v1/me: the page offers no job controls
  }
  if (gen !== state.keyGen) return;
  state.keyOk = true;
  setKeyStatus("ok", "Key accepted");
  applyRole(me ? me.role : null);
  fillPolicies(policies.items);
  startPolling();
  await defaultDemand();
  updatePlant(true);
}

// ------------------------------------------------------------------ the key's role
/** Whether a key of role `role` may do what needs role `needed` (read < operate < admin). */
function roleAllows(role, needed) {
  return ROLES.indexOf(role) >= 0 && ROLES.indexOf(role) >= ROLES.indexOf(needed);
}

/** Show the controls the key's role may use (data-needs-role), hide the others. */
function applyRole(role) {
  state.role = role;
  for (const el of document.querySelectorAll("[data-needs-role]")) {
    el.hidden = !roleAllows(role, el.dataset.needsRole);
  }
  $("role-hint").hidden = roleAllows(role, "admin");
  if (roleAllows(role, "admin")) loadChoices();
}

// ------------------------------------------------------------------ policies
/** A policy's safety verdict from its own evaluation (PolicyOut.safe). */
function safety(p) {
  if (p.safe === false) return { kind: "unsafe", text: "UNSAFE: only behind the shield" };
  if (p.safe === true) return { kind: "safe", text: "safe" };
  return { kind: "unknown", text: "not evaluated" };
}

function fillPolicies(items) {
  state.policies = items;
  fillReportPolicies();
  for (const id of ["plant-policy", "wi-policy"]) {
    const select = $(id);
    const chosen = select.value;
    select.replaceChildren(h("option", { value: "", text: "shipped default (shielded)" }));
    for (const p of items) {
      const flag = safety(p);
      const label = `${p.name.replace(/^shield:/, "")} (${p.algo}, ${p.reward}; ${flag.text})`;
      select.append(h("option", { value: `shield:${p.id}`, "data-safe": String(p.safe), text: `${label} behind the shield` }));
      // an unsafe policy is served only behind the shield: no unshielded choice
      if (p.safe !== false) {
        select.append(h("option", { value: p.id, "data-safe": String(p.safe), text: `${label} without the shield` }));
      }
    }
    select.append(
      h("option", { value: "operator", text: "operator emulation" }),
      h("option", { value: "shield:operator", text: "operator emulation behind the shield" }),
      h("option", { value: "shield:mpc", text: "mpc: re-planned hourly on the forecast, behind the shield" }),
      h("option", { value: "optimum", text: "optimum (perfect foresight)" }),
    );
    select.value = [...select.options].some((o) => o.value === chosen) ? chosen : "";
  }
}

// ------------------------------------------------------------------ the plant now
function field(id) {
  return $(id).value.trim();
}

/** The plant-now form as a state, or an error message naming the field. */
function readPlant() {
  const problems = [];
  const bad = (id, message) => {
    $(id).setAttribute("aria-invalid", "true");
    problems.push(message);
  };
  for (const el of $("plant-form").querySelectorAll("input, select")) el.removeAttribute("aria-invalid");
  const time = field("plant-time");
  if (!/^\d{4}-\d\d-\d\dT\d\d:\d\d/.test(time)) bad("plant-time", "Time: give a date and time.");
  const level = Number.parseFloat(field("plant-level"));
  if (!(level >= 0 && level <= 10)) bad("plant-level", "Tank level: give 0 to 10 m.");
  const demand = Number.parseFloat(field("plant-demand"));
  if (!(demand >= 0 && demand <= 20000)) bad("plant-demand", "Demand: give 0 to 20,000 m³/h.");
  const pump = $("plant-pump").value;
  const runs = {};
  for (const p of PUMPS) {
    const text = field(`run-${p}`) || "0";
    const minutes = Number(text);
    if (!(Number.isInteger(minutes) && minutes >= 0 && minutes <= 1440)) {
      bad(`run-${p}`, `Run time of ${p}: whole minutes, 0 to 1,440.`);
    }
    runs[p] = minutes;
  }
  const policy = $("plant-policy").value;
  if (problems.length) return { error: problems.join(" ") };
  const stamp = time.slice(0, 16);
  const sinceMidnight = Number(stamp.slice(11, 13)) * 60 + Number(stamp.slice(14, 16));
  if (pump !== "NOP" && sinceMidnight > 0) runs[pump] = Math.max(runs[pump], 1);
  const total = PUMPS.reduce((sum, p) => sum + runs[p], 0);
  const room = pump === "NOP" ? sinceMidnight - 1 : sinceMidnight;
  if (sinceMidnight > 0 && total > room) {
    for (const p of PUMPS) if (runs[p]) bad(`run-${p}`, "");
    return {
      error: `Run times today add up to ${total} min, more than the ${sinceMidnight} min since 00:00`
        + (pump === "NOP" ? " less the minute of the stop before now." : "."),
    };
  }
  return { time: stamp, level, demand, pump, runs, policy, sinceMidnight };
}

/**
 * The API's running pump and history for a plant state: the day from 00:00 to now, one
 * step a minute, the other pumps' run times first, idle time, then the running pump's
 * current run ending now.
 */
function plantHistory(plant) {
  if (plant.sinceMidnight === 0) return { running_pump: plant.pump };
  const pumps = [];
  for (const p of PUMPS) if (p !== plant.pump) for (let k = 0; k < plant.runs[p]; k += 1) pumps.push(p);
  const current = plant.pump === "NOP" ? 0 : plant.runs[plant.pump];
  while (pumps.length < plant.sinceMidnight - current) pumps.push("NOP");
  for (let k = 0; k < current; k += 1) pumps.push(plant.pump);
  return { running_pump: plant.pump, history: { pumps } };
}

function showPlant(plant, ahead = null) {
  drawGauge($("gauge"), plant.level, ahead);
  const margin = plant.level - LIMITS.safety;
  let where;
  if (plant.level < LIMITS.safety) where = `${num(-margin, 2)} m below the 3 m safety limit`;
  else if (plant.level >= LIMITS.overflow) where = "at the 10 m overflow";
  else if (plant.level < LIMITS.quality) where = `${num(margin, 2)} m above safety, below the 5 m quality level`;
  else where = `${num(margin, 2)} m above the 3 m safety limit`;
  $("gauge-caption").textContent = `Tank level ${num(plant.level, 2)} m: ${where}.`;
  const running = plant.pump === "NOP" ? "no pump running" : `${plant.pump} running for ${plant.runs[plant.pump]} min`;
  const today = PUMPS.map((p) => `${p} ${plant.runs[p]}`).join(", ");
  $("plant-summary").textContent = `${plant.time.replace("T", " ")} · ${num(plant.demand)} m³/h · ${running} · run today (min): ${today}.`;
}

async function defaultDemand() {
  if (state.demandTouched) return;
  const time = field("plant-time");
  try {
    const expected = await expectedDemand(time.slice(0, 16));
    if (!state.demandTouched) $("plant-demand").value = String(Math.round(expected.demand_m3h[0]));
  } catch {
    // keep the form's default; the plan will report a problem with the key or service
  }
}

async function expectedDemand(start) {
  if (!state.demand.has(start)) {
    const query = new URLSearchParams({ start, hours: HORIZON_HOURS, step_minutes: DEMAND_STEP_MINUTES });
    state.demand.set(start, api(`/dashboard/expected-demand?${query}`));
  }
  try {
    return await state.demand.get(start);
  } catch (err) {
    state.demand.delete(start);
    throw err;
  }
}

/** Read the plant form, show it, and ask for the recommendation and (with what-if reset) the plan. */
function updatePlant(resetWhatIf) {
  const plant = readPlant();
  showError($("plant-error"), plant.error);
  if (plant.error) return;
  showPlant(plant);
  if (resetWhatIf) {
    $("wi-level").value = plant.level.toFixed(2);
    $("wi-policy").value = plant.policy;
  }
  if (!state.keyOk) return;
  recommend(plant);
  plan();
}

// ------------------------------------------------------------------ recommendation
async function recommend(plant) {
  const gen = ++state.recGen;
  const section = $("recommendation");
  const body = $("rec-body");
  section.setAttribute("aria-busy", "true");
  const request = {
    timestamp: plant.time, tank_level_m: plant.level, demand_m3h: plant.demand,
    ...plantHistory(plant),
  };
  if (plant.policy) request.policy = plant.policy;
  try {
    const rec = await api("/v1/recommendations", { method: "POST", body: request });
    if (gen !== state.recGen) return;
    body.replaceChildren(...recommendationView(rec));
    showPlant(plant, rec.predicted_level_m);
  } catch (err) {
    if (gen !== state.recGen) return;
    body.replaceChildren(h("p", { class: "error", role: "alert", text: `No recommendation: ${err.message}` }));
  } finally {
    if (gen === state.recGen) section.setAttribute("aria-busy", "false");
  }
}

function recommendationView(rec) {
  const v = rec.shield;
  let verdict;
  if (v.intervened) {
    verdict = h("p", { class: "verdict intervened", id: "rec-verdict" },
      `Shield: ${v.proposed} is unsafe (${v.reason || "limit at risk"}); it runs ${v.action} instead.`);
  } else if (v.safe) {
    verdict = h("p", { class: "verdict safe", id: "rec-verdict" },
      `Shield: ${v.proposed} is safe for the next ${v.lookahead_minutes} min (level ${num(v.proposed_min_level_m, 2)}–${num(v.proposed_max_level_m, 2)} m).`);
  } else {
    verdict = h("p", { class: "verdict unsafe", id: "rec-verdict" }, `Shield: ${v.proposed} is unsafe: ${v.reason}`);
  }
  const scores = Object.entries(rec.scores);
  const values = scores.map(([, s]) => s);
  const low = Math.min(...values, 0);
  const span = Math.max(Math.max(...values) - low, 1e-9);
  const kind = { q_value: "Q-value", vote_share: "vote share", choice: "choice" }[rec.score_kind] || rec.score_kind;
  const rows = scores.map(([action, score]) => h("tr", { class: action === rec.action ? "chosen" : null },
    h("td", { text: action === rec.action ? `${action} ◀` : action }),
    h("td", { text: num(score, rec.score_kind === "q_value" ? 2 : 2) }),
    h("td", { class: "bar-cell" }, barOf((score - low) / span)),
    h("td", { text: num(rec.predicted_levels_m[action], 2) }),
  ));
  const isPump = rec.action !== "NOP";
  return [
    h("div", { class: `action${isPump ? " pump" : ""}` },
      h("strong", { id: "rec-action", text: rec.action }),
      h("span", { text: isPump ? "run this pump now" : "no pump now" })),
    h("p", { class: "meta", text: `Policy ${rec.policy_name} (${rec.kind}) proposed ${rec.policy_action}; decision at ${rec.time.replace("T", " ").slice(0, 16)}.` }),
    verdict,
    h("p", { class: "meta", id: "rec-ahead", text: `Level in ${rec.horizon_minutes} min with ${rec.action}: ${num(rec.predicted_level_m, 2)} m (${rec.demand_source}).` }),
    h("table", { class: "scores", id: "rec-scores" },
      h("caption", { class: "visually-hidden", text: "Each action's score and the level an hour ahead" }),
      h("thead", {}, h("tr", {},
        h("th", { scope: "col", text: "Action" }), h("th", { scope: "col", text: kind }),
        h("th", { scope: "col" }, h("span", { class: "visually-hidden", text: "Score bar" })),
        h("th", { scope: "col", text: "Level 1 h m" }))),
      h("tbody", {}, rows)),
  ];
}

function barOf(fraction) {
  const bar = h("span", { class: "bar", "aria-hidden": "true" });
  bar.style.width = `${Math.round(6 + 60 * fraction)}px`;
  return bar;
}

// ------------------------------------------------------------------ the plan
function readWhatIf() {
  const level = Number.parseFloat(field("wi-level"));
  const scale = Number.parseFloat(field("wi-scale"));
  const day = Number.parseFloat(field("wi-price-day"));
  const night = Number.parseFloat(field("wi-price-night"));
  const problems = [];
  if (!(level >= 0 && level <= 10)) problems.push("Initial level: 0 to 10 m.");
  if (!(scale >= 0 && scale <= 400)) problems.push("Demand forecast: 0 to 400 %.");
  if (!(day >= 0 && night >= 0)) problems.push("Prices: 0 €/kWh or more.");
  for (const [id, bad] of [["wi-level", !(level >= 0 && level <= 10)], ["wi-scale", !(scale >= 0 && scale <= 400)]]) {
    if (bad) $(id).setAttribute("aria-invalid", "true");
    else $(id).removeAttribute("aria-invalid");
  }
  if (problems.length) return { error: problems.join(" ") };
  const tariff = Array.from({ length: 24 }, (_, hour) => (NIGHT_HOURS.has(hour) ? night : day));
  return { level, scale, tariff, policy: $("wi-policy").value };
}

function planStatus(text) {
  $("plan-status").textContent = text;
}

async function plan() {
  const plant = readPlant();
  if (plant.error) {
    planStatus(`Cannot plan: ${plant.error}`);
    return;
  }
  const whatIf = readWhatIf();
  if (whatIf.error) {
    planStatus(`Cannot plan: ${whatIf.error}`);
    return;
  }
  if (!state.keyOk) {
    planStatus("Cannot plan: enter a valid API key first.");
    return;
  }
  const gen = ++state.planGen;
  const section = $("plan");
  section.dataset.state = "planning";
  section.setAttribute("aria-busy", "true");
  $("wi-submit").disabled = true;
  const began = performance.now();
  planStatus("Planning… (a shielded policy takes several seconds)");
  const base = {
    start: plant.time, initial_level_m: whatIf.level, horizon_hours: HORIZON_HOURS,
    trajectory_minutes: 15, tariff_eur_kwh: whatIf.tariff, ...plantHistory(plant),
  };
  let demandNote = "demand model";
  try {
    if (Math.abs(whatIf.scale - 100) > 1e-9) {
      const expected = await expectedDemand(plant.time);
      base.demand_forecast_m3h = expected.demand_m3h.map((v) => Math.round(v * whatIf.scale * 10) / 1000);
      base.demand_step_minutes = expected.step_minutes;
      demandNote = `demand model × ${num(whatIf.scale)} %`;
    }
  } catch (err) {
    if (gen !== state.planGen) return;
    finishPlan(gen, `Cannot plan: no demand forecast: ${err.message}`, "error");
    return;
  }
  const chosen = { key: "plan", policy: whatIf.policy, label: "plan" };
  const wanted = [chosen, ...COMPARE];
  const requests = new Map();
  const results = { plan: null, operator: null, optimum: null };
  const errors = {};
  const ask = (policy) => {
    if (!requests.has(policy)) {
      const body = { ...base };
      if (policy) body.policy = policy;
      requests.set(policy, api("/v1/schedules", { method: "POST", body }));
    }
    return requests.get(policy);
  };
  const start = plantMs(plant.time);
  const end = start + HORIZON_HOURS * 3600 * 1000;
  drawPlan(start, end, results, demandNote);
  await Promise.all(wanted.map(async (w) => {
    try {
      const schedule = await ask(w.policy);
      if (gen !== state.planGen) return;
      results[w.key] = schedule;
      drawPlan(start, end, results, demandNote);
    } catch (err) {
      errors[w.key] = err.message;
    }
  }));
  if (gen !== state.planGen) return;
  const seconds = (performance.now() - began) / 1000;
  const failed = Object.entries(errors);
  if (failed.length) {
    const message = failed.map(([k, m]) => `${k === "plan" ? "plan" : k}: ${m}`).join(" · ");
    finishPlan(gen, `Planned with errors in ${num(seconds, 1)} s: ${message}`, results.plan ? "ready" : "error");
  } else {
    const p = results.plan;
    finishPlan(gen, `Planned in ${num(seconds, 1)} s from ${plant.time.replace("T", " ")} at ${num(whatIf.level, 2)} m · ${demandNote} (${num(p.demand_m3)} m³) · ${p.policy_name}${p.shielded ? " behind the shield" : ""}.`, "ready");
  }
}

function finishPlan(gen, message, outcome) {
  if (gen !== state.planGen) return;
  const section = $("plan");
  section.dataset.state = outcome;
  section.setAttribute("aria-busy", "false");
  $("wi-submit").disabled = false;
  planStatus(message);
}

const ROW_LABELS = { plan: "Plan", operator: "Operator", optimum: "Optimum" };
const FULL_LABELS = { operator: "Operator emulation", optimum: "Optimum" };

function drawPlan(start, end, results, demandNote) {
  const series = [];
  const rows = [];
  const described = [];
  for (const key of ["plan", "operator", "optimum"]) {
    const s = results[key];
    series.push({ key, points: s ? s.trajectory.map((p) => [plantMs(p.time), p.tank_level_m]) : [] });
    rows.push({ key, label: ROW_LABELS[key], blocks: s ? s.blocks : [] });
    if (s) {
      const pumps = s.blocks.filter((b) => b.pump !== "NOP")
        .map((b) => `${b.pump} ${clock(plantMs(b.start))}–${clock(plantMs(b.end))}`);
      described.push(`${key === "plan" ? `Plan (${s.policy_name})` : ROW_LABELS[key]}: from ${num(s.initial_level_m, 2)} m to ${num(s.end_level_m, 2)} m, lowest ${num(s.min_level_m, 2)} m, highest ${num(s.max_level_m, 2)} m; pumps ${pumps.join(", ") || "none"}.`);
    }
  }
  drawLevelChart($("level-chart"), start, end, series);
  drawGantt($("gantt"), start, end, rows);
  const span = `${dayClock(start)} to ${dayClock(end)}, ${demandNote}. `;
  $("chart-desc").textContent = span + (described.join(" ") || "Planning…");
  $("gantt-desc").textContent = described.join(" ") || "Planning…";
  $("legend-plan").textContent = results.plan ? `plan: ${results.plan.policy_name}` : "plan";
  compareTable(results);
  blocksTable(results.plan);
  storedWaterNote(results);
}

function starts(schedule) {
  return schedule.constraints.days.reduce(
    (sum, day) => sum + Object.values(day.pump_starts).reduce((a, b) => a + b, 0), 0);
}

function compareTable(results) {
  const optimum = results.optimum;
  const tbody = $("plan-table").tBodies[0];
  tbody.replaceChildren();
  for (const key of ["plan", "operator", "optimum"]) {
    const s = results[key];
    const label = key !== "plan" ? FULL_LABELS[key] : s ? `Plan: ${s.policy_name}` : "Plan";
    if (!s) {
      tbody.append(h("tr", { "data-plan": key }, h("th", { scope: "row", text: label }), h("td", { colspan: 7, text: "…" })));
      continue;
    }
    let versus = "—";
    if (optimum && key !== "optimum") {
      const useCost = s.cost !== null && optimum.cost !== null && optimum.cost > 0;
      const a = useCost ? s.cost : s.energy_kwh;
      const b = useCost ? optimum.cost : optimum.energy_kwh;
      if (b > 0) versus = `${a >= b ? "+" : "−"}${num(Math.abs((a / b - 1) * 100), 1)} %`;
    }
    const feasible = s.constraints.feasible;
    const limits = h("td", { class: feasible ? "ok" : "bad", title: s.constraints.violations.join(" ") || null },
      feasible ? "kept ✓" : `✗ ${s.constraints.violations.length} broken`);
    tbody.append(h("tr", { "data-plan": key },
      h("th", { scope: "row", text: label }),
      h("td", { text: num(s.energy_kwh) }),
      h("td", { text: num(s.cost, 2) }),
      h("td", { text: versus }),
      h("td", { text: `${num(s.min_level_m, 2)}–${num(s.max_level_m, 2)}` }),
      h("td", { text: num(s.end_level_m, 2) }),
      h("td", { text: String(starts(s)) }),
      limits));
    if (!feasible) {
      tbody.append(h("tr", { class: "violations" }, h("td", { colspan: 8, class: "bad", text: s.constraints.violations.join(" ") })));
    }
  }
}

/** Say when a plan beats the optimum only by ending lower (water taken from the tank). */
function storedWaterNote(results) {
  const notes = [];
  const optimum = results.optimum;
  for (const key of ["plan", "operator"]) {
    const s = results[key];
    if (!s || !optimum) continue;
    const lower = optimum.end_level_m - s.end_level_m;
    if (lower > 0.05) {
      notes.push(`${key === "plan" ? "The plan" : "The operator emulation"} ends ${num(lower, 2)} m lower than the optimum: part of its saving is water taken from the tank.`);
    }
  }
  const el = $("plan-note");
  el.textContent = notes.join(" ");
  el.hidden = !notes.length;
}

function blocksTable(schedule) {
  const tbody = $("blocks-table").tBodies[0];
  tbody.replaceChildren();
  if (!schedule) return;
  for (const b of schedule.blocks) {
    tbody.append(h("tr", {},
      h("td", { text: schedule.policy_name }),
      h("td", { text: dayClock(plantMs(b.start)) }),
      h("td", { text: dayClock(plantMs(b.end)) }),
      h("td", { text: b.pump }),
      h("td", { text: num(b.energy_kwh) }),
      h("td", { text: `${num(b.start_level_m, 2)} → ${num(b.end_level_m, 2)}` })));
  }
}

// ------------------------------------------------------------------ jobs
function startPolling() {
  stopPolling();
  state.pollTick = 0;
  const loop = async () => {
    if (!state.keyOk) return;
    await refreshRuns();
    if (state.pollTick % 3 === 0) await refreshReports();
    if (state.pollTick % 2 === 0) await refreshDatasets();
    if (state.pollTick % 10 === 0) await refreshHealth();
    state.pollTick += 1;
    if (state.keyOk) state.pollTimer = setTimeout(loop, POLL_MS);
  };
  loop();
}

function stopPolling() {
  if (state.pollTimer !== null) clearTimeout(state.pollTimer);
  state.pollTimer = null;
}

async function refreshRuns() {
  try {
    const page = await api("/v1/training-runs?limit=20");
    renderRuns(page.items);
    $("runs-status").textContent = `${page.total} run(s); updated ${new Date().toLocaleTimeString("en-GB")}, every ${POLL_MS / 1000} s.`;
  } catch (err) {
    if (err.status !== 401) $("runs-status").textContent = `Cannot list the runs: ${err.message}`;
  }
}

function progressOf(job, label) {
  const p = job.progress;
  return [
    h("progress", { max: Math.max(p.steps, 1), value: p.step, "aria-label": `Progress of ${label}` }),
    " ",
    h("span", { text: `${num(100 * p.fraction, 0)} %` }),
  ];
}

/** Keep a cell's progress bar (the same element, for assistive technology) up to date. */
function updateProgress(cell, job, label) {
  let bar = cell.querySelector("progress");
  if (!bar) {
    cell.replaceChildren(...progressOf(job, label));
    bar = cell.querySelector("progress");
  }
  bar.max = Math.max(job.progress.steps, 1);
  bar.value = job.progress.step;
  bar.setAttribute("aria-valuetext", `${job.progress.step} of ${job.progress.steps} updates`);
  cell.querySelector("span").textContent = `${num(100 * job.progress.fraction, 0)} %`;
  bar.title = `${num(job.progress.step)} of ${num(job.progress.steps)} updates`;
}

/** A failed job's reason, shown (the first 160 characters; the whole in its title). */
function failureOf(error) {
  const text = error.length > 160 ? `${error.slice(0, 157)}…` : error;
  return h("span", { class: "error job-error", role: "note", title: error, text: `Failed: ${text}` });
}

function stateBadge(job) {
  const cancelling = job.cancel_requested && (job.state === "running" || job.state === "queued");
  return h("span", { class: `state ${job.state}`, text: cancelling ? `${job.state}, cancelling` : job.state });
}

function renderRuns(items) {
  const tbody = $("runs-table").tBodies[0];
  const seen = new Set();
  items.forEach((run, index) => {
    let row = state.runRows.get(run.id);
    if (!row) {
      row = h("tr", { "data-run-id": run.id },
        h("td", { class: "name" }), h("td", { class: "learner" }), h("td", { class: "state-cell" }), h("td"), h("td"), h("td", { class: "action-cell" }));
      state.runRows.set(run.id, row);
    }
    const [name, learner, stateCell, progress, beat, action] = row.cells;
    name.textContent = run.name;
    name.title = run.id;
    learner.textContent = `${run.algo} · ${run.reward} · ${run.replay}`;
    stateCell.replaceChildren(stateBadge(run));
    row.dataset.state = run.state;
    updateProgress(progress, run, run.name);
    beat.textContent = run.state === "running" ? ago(run.heartbeat_at) : ago(run.finished_at || run.created_at);
    const cancellable = (run.state === "queued" || run.state === "running") && !run.cancel_requested;
    const button = action.querySelector("button");
    if (cancellable && !button) {
      action.replaceChildren(h("button", {
        type: "button", class: "secondary", "aria-label": `Cancel training run ${run.name}`,
        onclick: () => cancelRun(run.id, run.name), text: "Cancel",
      }));
    } else if (!cancellable) {
      action.replaceChildren(run.error ? failureOf(run.error) : "");
    }
    if (tbody.rows[index] !== row) tbody.insertBefore(row, tbody.rows[index] || null);
    seen.add(run.id);
  });
  for (const [id, row] of state.runRows) {
    if (!seen.has(id)) {
      row.remove();
      state.runRows.delete(id);
    }
  }
  if (!items.length) $("runs-table").tBodies[0].replaceChildren(h("tr", {}, h("td", { colspan: 6, class: "placeholder", text: "No training runs." })));
  else for (const row of [...tbody.rows]) if (!row.dataset.runId) row.remove();
}

async function cancelRun(id, name) {
  const row = state.runRows.get(id);
  const button = row && row.querySelector("button");
  if (button) button.disabled = true;
  showError($("runs-error"), "");
  $("runs-message").textContent = `Cancelling ${name}…`;
  const hadFocus = button && document.activeElement === button;
  try {
    const run = await api(`/v1/training-runs/${encodeURIComponent(id)}/cancel`, { method: "POST" });
    $("runs-message").textContent = `Cancel of ${name} accepted: ${run.state}${run.cancel_requested && run.state === "running" ? ", stopping" : ""}.`;
    if (hadFocus) $("runs-message").focus(); // the button goes away with the next update
  } catch (err) {
    $("runs-message").textContent = "";
    showError($("runs-error"), `Cannot cancel ${name}: ${err.message}`);
    if (button) button.disabled = false;
  }
  await refreshRuns();
}

async function refreshReports() {
  try {
    const page = await api("/v1/reports?limit=20");
    renderReports(page.items);
    $("reports-status").textContent = `${page.total} report(s); updated ${new Date().toLocaleTimeString("en-GB")}.`;
  } catch (err) {
    if (err.status !== 401) $("reports-status").textContent = `Cannot list the reports: ${err.message}`;
  }
}

function renderReports(items) {
  const tbody = $("reports-table").tBodies[0];
  if (!items.length) {
    state.reportRows.clear();
    tbody.replaceChildren(h("tr", {}, h("td", { colspan: 5, class: "placeholder", text: "No reports." })));
    return;
  }
  const seen = new Set();
  items.forEach((report, index) => {
    const title = (report.request && report.request.title) || `report ${report.id.slice(0, 8)}`;
    const url = report.report_html && report.report_html.url;
    const sig = JSON.stringify([report.state, report.cancel_requested, report.progress.step, url]);
    let known = state.reportRows.get(report.id);
    if (!known || known.sig !== sig) {
      // A changed report gets a new row; an unchanged one keeps its own (and the focus on its link).
      const page = url
        ? h("a", { href: url, onclick: (ev) => openReport(ev, url), text: "Open page", "aria-label": `Open the page of ${title}` })
        : report.error
          ? failureOf(report.error)
          : h("span", { class: "placeholder", text: report.state === "succeeded" ? "no page" : "not yet" });
      const row = h("tr", { "data-report-id": report.id, "data-state": report.state },
        h("td", { class: "name", text: title, title: report.id }),
        h("td", {}, stateBadge(report)),
        h("td", {}, progressOf(report, title)),
        h("td", { class: "created" }),
        h("td", {}, page));
      if (known) known.row.replaceWith(row);
      known = { row, sig };
      state.reportRows.set(report.id, known);
    }
    known.row.querySelector(".created").textContent = ago(report.created_at);
    if (tbody.rows[index] !== known.row) tbody.insertBefore(known.row, tbody.rows[index] || null);
    seen.add(report.id);
  });
  for (const [id, known] of state.reportRows) {
    if (!seen.has(id)) {
      known.row.remove();
      state.reportRows.delete(id);
    }
  }
  for (const row of [...tbody.rows]) if (!row.dataset.reportId) row.remove();
}

/** A report's page needs the key: fetch it and show it from a blob in a new tab. */
async function openReport(event, url) {
  event.preventDefault();
  showError($("reports-error"), "");
  const tab = window.open("", "_blank");
  try {
    const html = await api(url, { text: true });
    const blob = URL.createObjectURL(new Blob([html], { type: "text/html" }));
    if (tab) tab.location.href = blob;
    else location.href = blob;
  } catch (err) {
    if (tab) tab.close();
    showError($("reports-error"), `Cannot open the report: ${err.message}`);
  }
}

// ------------------------------------------------------------------ data sets
const FORECASTER_WORDS = {
  ready: "ready", queued: "queued", running: "training", failed: "failed", cancelled: "cancelled",
  missing: "not trained", unavailable: "none (set too short)",
};

async function refreshDatasets() {
  try {
    const [sets, jobs] = await Promise.all([api("/v1/datasets?limit=50"), api("/v1/dataset-jobs?limit=20")]);
    state.datasets = sets.items;
    renderDatasets(sets.items);
    renderDatasetJobs(jobs.items);
    fillDatasetSelects();
    $("datasets-status").textContent = `${sets.total} data set(s), ${jobs.total} data-set job(s); updated ${new Date().toLocaleTimeString("en-GB")}.`;
  } catch (err) {
    if (err.status !== 401) $("datasets-status").textContent = `Cannot list the data sets: ${err.message}`;
  }
}

function forecasterCell(f) {
  const badge = h("span", { class: `state ${f.state}`, title: f.detail, text: FORECASTER_WORDS[f.state] || f.state });
  if (f.state === "running" || f.state === "queued") {
    return [badge, " ", h("span", { text: `${num(100 * f.progress.fraction, 0)} %` })];
  }
  if (f.error) return [badge, " ", failureOf(f.error)];
  return [badge];
}

function renderDatasets(items) {
  const tbody = $("datasets-table").tBodies[0];
  if (!items.length) {
    tbody.replaceChildren(h("tr", {}, h("td", { colspan: 5, class: "placeholder", text: "No data sets: upload or generate one." })));
    return;
  }
  tbody.replaceChildren(...items.map((d) => {
    const days = d.days_per_split;
    return h("tr", { "data-dataset-id": d.id, "data-forecaster": d.forecaster.state },
      h("td", { class: "name", text: d.name, title: d.id }),
      h("td", { text: d.source }),
      h("td", { text: `${days.train || 0} · ${days.eval || 0} · ${days.test || 0}` }),
      h("td", { class: "forecaster" }, forecasterCell(d.forecaster)),
      h("td", { text: ago(d.created_at) }));
  }));
}

function renderDatasetJobs(items) {
  const tbody = $("dsjobs-table").tBodies[0];
  if (!items.length) {
    tbody.replaceChildren(h("tr", {}, h("td", { colspan: 5, class: "placeholder", text: "No data-set jobs." })));
    return;
  }
  tbody.replaceChildren(...items.map((job) => {
    const when = job.state === "running" ? ago(job.heartbeat_at) : ago(job.finished_at || job.created_at);
    const phase = job.state === "running" ? ` (${job.phase === "generating" ? "generating" : "forecaster"})` : "";
    return h("tr", { "data-dsjob-id": job.id, "data-state": job.state },
      h("td", { class: "name", text: job.name, title: job.id }),
      h("td", { text: job.kind + phase }),
      h("td", {}, stateBadge(job)),
      h("td", {}, progressOf(job, job.name)),
      h("td", {}, job.error ? failureOf(job.error) : when));
  }));
}

function fillDatasetSelects() {
  for (const id of ["run-dataset", "rep-dataset"]) {
    const select = $(id);
    const chosen = select.value;
    select.replaceChildren(...state.datasets.map((d) => {
      const days = d.days_per_split;
      return h("option", { value: d.id, text: `${d.name} (${days.train || 0} · ${days.eval || 0} · ${days.test || 0} days; forecaster ${FORECASTER_WORDS[d.forecaster.state] || d.forecaster.state})` });
    }));
    if (!state.datasets.length) select.append(h("option", { value: "", text: "no data set yet" }));
    select.value = [...select.options].some((o) => o.value === chosen) ? chosen : select.options[0].value;
  }
}

/** The report's policy choices: built-ins, mpc, and every policy (unsafe ones only shielded). */
function fillReportPolicies() {
  const box = $("rep-policies");
  const checked = new Set([...box.querySelectorAll("input:checked")].map((i) => i.value));
  const first = !box.querySelector("input");
  const choices = [
    { value: "recorded", text: "recorded" }, { value: "operator", text: "operator emulation" },
    { value: "mpc", text: "mpc (forecaster)" }, { value: "shield:mpc", text: "mpc behind the shield" },
    { value: "mpc:perfect", text: "mpc, perfect forecast" },
  ];
  for (const p of state.policies) {
    const flag = safety(p);
    if (p.safe !== false) choices.push({ value: p.id, text: `${p.name} (${flag.text})`, kind: flag.kind });
    choices.push({ value: `shield:${p.id}`, text: `${p.name} behind the shield${p.safe === false ? " (unsafe alone)" : ""}`, kind: flag.kind });
  }
  const legend = box.querySelector("legend");
  box.replaceChildren(legend, ...choices.map((c, i) => {
    const id = `rep-policy-${i}`;
    const on = first ? c.value === "recorded" || c.value === "operator" : checked.has(c.value);
    return h("label", { for: id, class: c.kind === "unsafe" ? "unsafe" : null },
      h("input", { id, type: "checkbox", value: c.value, checked: on }), c.text);
  }));
}

/** The learners and rewards a training run may use, from the service's OpenAPI document. */
async function loadChoices() {
  if (state.choices) return;
  try {
    const response = await fetch("/openapi.json", { cache: "no-store" });
    const props = (await response.json()).components.schemas.TrainingRunCreate.properties;
    state.choices = { algo: props.algo.enum, reward: props.reward.enum };
  } catch {
    return; // keep the form's defaults
  }
  for (const [id, key, preferred] of [["run-algo", "algo", "rem"], ["run-reward", "reward", "pi1"]]) {
    const select = $(id);
    select.replaceChildren(...state.choices[key].map((v) => h("option", { value: v, text: v })));
    select.value = state.choices[key].includes(preferred) ? preferred : state.choices[key][0];
  }
}

function formMessage(id, text) {
  const el = $(id);
  el.textContent = text;
  if (text) el.focus();
}

async function submitJob(button, errorId, messageId, work) {
  button.disabled = true;
  showError($(errorId), "");
  try {
    formMessage(messageId, await work());
  } catch (err) {
    formMessage(messageId, "");
    showError($(errorId), err.message);
  } finally {
    button.disabled = false;
  }
  await refreshDatasets();
}

async function uploadDataset(event) {
  event.preventDefault();
  const file = $("up-file").files[0];
  await submitJob($("up-submit"), "datasets-error", "datasets-message", async () => {
    if (!file) throw new ApiError(0, "File: choose a CSV or Parquet SCADA log to upload.");
    const form = new FormData();
    form.append("file", file, file.name);
    if (field("up-name")) form.append("name", field("up-name"));
    form.append("repair", $("up-repair").checked ? "true" : "false");
    const d = await api("/v1/datasets", { method: "POST", body: form });
    $("upload-form").reset();
    return `Uploaded ${d.name}: ${num(d.rows)} rows, ${d.days_per_split.train || 0} training days; forecaster ${FORECASTER_WORDS[d.forecaster.state] || d.forecaster.state}.`;
  });
}

function wholeNumber(id, label, low, high) {
  const text = field(id);
  const value = Number(text);
  if (!text || !Number.isInteger(value) || value < low || value > high) {
    throw new ApiError(0, `${label}: give a whole number from ${num(low)} to ${num(high)}.`);
  }
  return value;
}

async function generateDataset(event) {
  event.preventDefault();
  await submitJob($("gen-submit"), "datasets-error", "datasets-message", async () => {
    const body = {
      years: wholeNumber("gen-years", "Years", 1, 5),
      seed: wholeNumber("gen-seed", "Seed", 0, 2 ** 31 - 1),
      start: field("gen-start"),
    };
    if (field("gen-name")) body.name = field("gen-name");
    const job = await api("/v1/datasets/generate", { method: "POST", body });
    return `Generating ${job.name}: job ${job.id.slice(0, 8)} ${job.state} (${job.progress.steps} steps: the days, then the forecaster).`;
  });
}

async function startRun(event) {
  event.preventDefault();
  await submitJob($("run-submit"), "start-error", "start-message", async () => {
    const dataset = $("run-dataset").value;
    if (!dataset) throw new ApiError(0, "Data set: upload or generate one first.");
    const body = {
      dataset_id: dataset, algo: $("run-algo").value, reward: $("run-reward").value,
      steps: wholeNumber("run-steps", "Updates", 1, 10_000_000),
      seed: wholeNumber("run-seed", "Seed", 0, 2 ** 31 - 1),
      eval_days: wholeNumber("run-eval-days", "Eval days", 0, 3660),
    };
    const run = await api("/v1/training-runs", { method: "POST", body });
    await refreshRuns();
    return `Training run ${run.name} ${run.state}.`;
  });
}

async function startReport(event) {
  event.preventDefault();
  await submitJob($("rep-submit"), "start-error", "start-message", async () => {
    const dataset = $("rep-dataset").value;
    if (!dataset) throw new ApiError(0, "Data set: upload or generate one first.");
    const policies = [...$("rep-policies").querySelectorAll("input:checked")].map((i) => i.value);
    if (!policies.length) throw new ApiError(0, "Policies: tick at least one.");
    const body = { dataset_id: dataset, policies, period: $("rep-period").value,
      days: wholeNumber("rep-days", "Days", 1, 3660) };
    if ($("rep-tariff").value) body.tariff = $("rep-tariff").value;
    const report = await api("/v1/reports", { method: "POST", body });
    await refreshReports();
    return `Report ${report.id.slice(0, 8)} ${report.state}: ${policies.length} policies on ${body.days} ${body.period} day(s).`;
  });
}

async function refreshHealth() {
  const el = $("health");
  try {
    const response = await fetch("/healthz", { cache: "no-store" });
    const body = await response.json();
    el.textContent = body.status === "ok" ? "service: ok" : `service: ${body.status} (${body.database})`;
  } catch (err) {
    el.textContent = `service: no answer (${err.message})`;
  }
}

// ------------------------------------------------------------------ wiring
function init() {
  $("plant-zone").textContent = zoneName(PLANT_OFFSET_MIN);
  $("plant-time").value = nowLocal();
  const plant = readPlant();
  if (!plant.error) showPlant(plant);
  drawPlan(Date.parse(`${field("plant-time")}:00Z`), Date.parse(`${field("plant-time")}:00Z`) + HORIZON_HOURS * 3600 * 1000,
    { plan: null, operator: null, optimum: null }, "demand model");
  $("chart-desc").textContent = "No plan yet.";
  $("gantt-desc").textContent = "No plan yet.";
  $("key-form").addEventListener("submit", (event) => {
    event.preventDefault();
    const input = $("api-key");
    const key = input.value.trim();
    input.value = "";
    useKey(key || null);
  });
  $("key-forget").addEventListener("click", () => {
    $("api-key").value = "";
    useKey(null);
  });
  $("plant-form").addEventListener("submit", (event) => {
    event.preventDefault();
    updatePlant(true);
  });
  $("plant-demand").addEventListener("input", () => { state.demandTouched = true; });
  $("whatif-form").addEventListener("submit", (event) => {
    event.preventDefault();
    plan();
  });
  $("wi-reset").addEventListener("click", () => {
    $("wi-scale").value = "100";
    updatePlant(true);
  });
  $("upload-form").addEventListener("submit", uploadDataset);
  $("generate-form").addEventListener("submit", generateDataset);
  $("run-form").addEventListener("submit", startRun);
  $("report-form").addEventListener("submit", startReport);
  window.addEventListener("hashchange", () => {
    const key = keyFromFragment();
    if (key) useKey(key);
  });
  refreshHealth();
  const key = keyFromFragment() || storedKey();
  if (key) useKey(key);
  else setKeyStatus("missing", "No API key: enter one to see the plant.");
}

init();

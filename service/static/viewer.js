// voxcast viewer: drives the HTTP API from the browser. Plain JS, no dependencies, no build step.
"use strict";

const TOKEN_KEY = "voxcast.token";
// While dragging (orbit, pan, zoom, pinch) every frame is full-size, asked with this deadline: the
// server renders the finest level of the grid its cost model predicts within it and says which
// (X-Resolution). One frame is in flight at a time, so they come about 1000 / (deadline + the
// answer's transfer and decode) a second: 60 ms gives some 15, about what a drag needs to stay with
// the pointer; a shorter deadline mostly buys a coarser level (the transfer, the decode and the
// server's fixed costs stay), a longer one fewer frames.
const DRAG_DEADLINE_MS = 60;
// A freshly uploaded mesh is shown at this resolution first, then at the one chosen, which replaces
// it. Each new resolution is a new voxelization (a coarser grid is a level of a finer one, not the
// other way round), at these sizes mostly a cost per triangle: a 278k-triangle scan's first frame
// (460x273) cost the server 0.8 s of CPU at 64³, 0.8 s at 128³, 1.2 s at 256³, 1.9 s at 512³. So
// 64³ is about as soon as any first frame can come, and steps in between would each cost about as
// much again: with 128³ and 256³ on the way, the 512³ frame came 9.8 s after the upload, not 7.7 s
// (2 cores shared with other work, load 7-9). The upload asks the server to build it at once
// (`prepare`), so the first frame's request finds that build under way instead of starting one.
const FIRST_RESOLUTION = 64;
// Drag frames stay on the voxel surface whatever the Surface menu says: a contour frame cannot come
// from a coarser level (the service voxelizes its grid again at its own resolution), so under a
// deadline it would lose the levels that keep a drag moving; the release asks for the menu's.
// The menu starts on the API's default (voxel), not on contour, though a contour frame is 10-20x
// closer to the mesh in depth (study section 4): the final frame would come later, 1.2-1.35x for a
// new camera, and 2.3x (the bunny) to 5.6x (a 270k-triangle scan) after a lower resolution is
// chosen, whose grid is a level that has no contours (see the README's viewer paragraph).
const DRAG_SURFACE = "voxel";
const FULL_AFTER_WHEEL_MS = 250;  // the wheel has no "release": the final frame follows a pause
const SLOW_HINT_MS = 4000;
const STATS_SIZE = [160, 120];    // the camera rays the jump statistics cast (the default view)
const DIAGONAL = [1, 0.8, 1.4];   // the server's default framing direction (engine.Camera.framing)
const FRAMING_MARGIN = 0.05;
const MAX_ELEVATION = 1.5;        // radians; the camera's up (0,1,0) must never be the view direction
// What the API offered when this page was written; the live list comes from /openapi.json.
const FALLBACK = {
  structure: { enum: ["array", "octree", "k3tree"], default: "k3tree" },
  mode: { enum: ["shaded", "depth", "normals", "jumps"], default: "shaded" },
  surface: { enum: ["voxel", "contour"], default: "voxel" },
  resolution: { minimum: 16, maximum: 2048, default: 256 },
  view: { enum: ["iso", "front", "back", "right", "left", "top", "bottom"] },
};
// The named views (engine.camera.VIEWS): the direction from the mesh's centre towards the eye,
// and the view's up (top and bottom look along y, so their up is along z).
const VIEWS = {
  iso: [[1, 1, 1], [0, 1, 0]], front: [[0, 0, 1], [0, 1, 0]], back: [[0, 0, -1], [0, 1, 0]],
  right: [[1, 0, 0], [0, 1, 0]], left: [[-1, 0, 0], [0, 1, 0]], top: [[0, 1, 0], [0, 0, -1]],
  bottom: [[0, -1, 0], [0, 0, 1]],
};

const $ = (selector) => document.querySelector(selector);
const img = $("#frame img");

// ---- vectors ---------------------------------------------------------------------------------
const add = (a, b) => a.map((v, i) => v + b[i]);
const sub = (a, b) => a.map((v, i) => v - b[i]);
const scale = (a, s) => a.map((v) => v * s);
const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
const length = (a) => Math.sqrt(dot(a, a));
const normalize = (a) => scale(a, 1 / length(a));
const vec = (a, digits = 7) => a.map((v) => +v.toPrecision(digits)).join(",");

// ---- the API -----------------------------------------------------------------------------------
class ApiError extends Error {
  constructor(status, detail) {
    super(detail);
    this.status = status;
  }
}

async function api(path, options = {}) {
  const headers = new Headers(options.headers || {});
  const token = localStorage.getItem(TOKEN_KEY);
  if (token) headers.set("Authorization", `Bearer ${token}`);
  const response = await fetch(path, { ...options, headers });
  if (response.ok) return response;
  let detail = `${response.status} ${response.statusText}`;
  try {
    detail = (await response.json()).detail || detail;
  } catch (_) { /* not JSON: keep the status line */ }
  if (response.status === 401) $("#auth").hidden = false;
  throw new ApiError(response.status, detail);
}

// The query parameter `name` of the frame route, as the live OpenAPI document describes it.
async function frameParameters() {
  try {
    const doc = await (await fetch("/openapi.json")).json();
    const params = doc.paths["/meshes/{mesh_id}/frame"].get.parameters;
    return Object.fromEntries(params.map((p) => [p.name, p.schema || {}]));
  } catch (_) {
    return {};  // an older server, or a proxy that hides the schema: the fallbacks below
  }
}

// ---- errors ------------------------------------------------------------------------------------
let errorSource = null;

function showError(source, error, context) {
  errorSource = source;
  $("#error-text").textContent = context ? `${context}: ${error.message}` : error.message;
  $("#error").hidden = false;
}

function clearError(source) {
  if (errorSource === source) {
    $("#error").hidden = true;
    errorSource = null;
  }
}

// ---- state -------------------------------------------------------------------------------------
const state = {
  kinds: FALLBACK.structure.enum,
  mesh: null,      // the MeshInfo shown
  orbit: null,     // {target, distance, azimuth, elevation}: the camera around its target
  view: null,      // a named view the frame shows (asked of the server by name) until the camera moves
  statsDue: true,  // the statistics follow the first full frame of a mesh and resolution
};

function setOptions(select, values, chosen, label = (v) => v) {
  select.replaceChildren(...values.map((v) => new Option(label(v), v, false, String(v) === String(chosen))));
}

function eyeOf(orbit) {
  const { azimuth: az, elevation: el } = orbit;
  const direction = [Math.cos(el) * Math.sin(az), Math.sin(el), Math.cos(el) * Math.cos(az)];
  return add(orbit.target, scale(direction, orbit.distance));
}

// The frame's right and up directions in the mesh's coordinates, as the engine's camera has them.
function screenAxes(orbit) {
  const forward = normalize(sub(orbit.target, eyeOf(orbit)));
  const right = normalize(cross(forward, [0, 1, 0]));
  return { right, up: cross(right, forward) };
}

function frameSize() {
  const box = $("#frame");
  return [Math.max(1, Math.round(box.clientWidth)), Math.max(1, Math.round(box.clientHeight))];
}

const orthographic = () => $("#orthographic").checked;
const tanHalfFov = () => Math.tan((+$("#fov").value * Math.PI) / 360);

// The server's camera of engine.Camera.framing as an orbit: looking at the centre of the bounds
// from `direction` (DIAGONAL: the default camera; a named view's), `upHint` up. Perspective: the
// nearest eye from which every corner projects inside the frame, less a margin. Orthographic: the
// smallest ortho_height that holds the corners so, as the distance whose perspective frame is that
// high at the target (orthoHeight), so that a zoom or a pan scales alike in both projections.
// The elevation stops short of the poles (MAX_ELEVATION), the orbit's up being +y: a top or bottom
// view's orbit is the nearest one, its up the view's (az 0: -z up from above, +z from below).
function framing(bounds, fovDegrees, direction = DIAGONAL, upHint = [0, 1, 0]) {
  const [width, height] = frameSize();
  const [lo, hi] = bounds;
  const target = scale(add(lo, hi), 0.5);
  const d = normalize(direction);
  const right = normalize(cross(scale(d, -1), upHint));
  const up = cross(right, scale(d, -1));
  const extent = length(sub(hi, lo));
  const corners = [];
  for (const x of [lo[0], hi[0]]) for (const y of [lo[1], hi[1]]) for (const z of [lo[2], hi[2]]) {
    const c = sub([x, y, z], target);
    corners.push([dot(c, right), dot(c, up), dot(c, d)]);
  }
  let distance;
  if (orthographic()) {
    const half = Math.max(...corners.map(([x, y]) => Math.max(Math.abs(y), (Math.abs(x) * height) / width)))
      / (1 - 2 * FRAMING_MARGIN);
    distance = (half > 0 ? 2 * half : extent || 1) / (2 * Math.tan((fovDegrees * Math.PI) / 360));
  } else {
    const tanV = Math.tan((fovDegrees * Math.PI) / 360) * (1 - 2 * FRAMING_MARGIN);
    const tanH = (tanV * width) / height;
    distance = Math.max(...corners.map(([x, y, z]) => Math.max(z + Math.abs(x) / tanH, z + Math.abs(y) / tanV)));
    if (!(distance > 0)) distance = extent || 1;
    if (extent) distance = Math.max(distance, 1e-3 * extent);
  }
  const elevation = Math.max(-MAX_ELEVATION, Math.min(MAX_ELEVATION, Math.asin(d[1])));
  return { target, distance, azimuth: Math.atan2(d[0], d[2]), elevation };
}

// An orthographic frame's height: the perspective frame's at the target, so toggling keeps the size.
const orthoHeight = (orbit) => 2 * orbit.distance * tanHalfFov();

function viewOrbit(name) {
  return framing(state.mesh.bounds, +$("#fov").value, ...VIEWS[name]);
}

// The camera moves off a named view: from here on the page sends its own eye, from the view's orbit.
function leaveView() {
  if (!state.view) return;
  state.orbit = viewOrbit(state.view);
  state.view = null;
  markView();
}

function markView() {
  document.querySelectorAll("#views button").forEach((b) => {
    b.setAttribute("aria-pressed", String(b.dataset.view === state.view));
  });
}

function showView(name) {
  if (!state.mesh) return;
  state.view = name;
  state.orbit = viewOrbit(name);  // where a drag continues from
  markView();
  requestFrame();
}

function sunDirection() {
  const az = (+$("#sun-azimuth").value * Math.PI) / 180;
  const el = (+$("#sun-elevation").value * Math.PI) / 180;
  // the direction its light travels: from the sun towards the model
  return [-Math.cos(el) * Math.sin(az), -Math.sin(el), -Math.cos(el) * Math.cos(az)];
}

// The frame's query: the controls' scene and camera at `resolution` (the one chosen unless given),
// with `deadline` (ms) when the server may pick a coarser level to keep it (and, with ambient
// occlusion on, fewer AO rays first: a moving frame shows the shape; the final one has them all).
function frameQuery(width, height, resolution = $("#resolution").value, deadline = 0) {
  const q = new URLSearchParams({
    structure: $("#structure").value,
    resolution,
    mode: $("#mode").value,
    // every mode: the depth, the normals and the jumps follow it too; a drag's frame is the voxels'
    // (DRAG_SURFACE: its levels)
    surface: deadline ? DRAG_SURFACE : $("#surface").value,
    width, height,
    fov: $("#fov").value,
  });
  if (deadline) q.set("deadline_ms", deadline);
  if (state.view) {
    q.set("view", state.view);  // by name: the server frames it (the same frame as GET /frame?view=...)
  } else {
    const orbit = state.orbit;
    // an orthographic eye is the image plane: kept a mesh's size behind the orbit's, so a zoom
    // (a smaller ortho_height) never cuts the mesh
    const back = orthographic() ? length(sub(...state.mesh.bounds)) : 0;
    q.set("eye", vec(eyeOf({ ...orbit, distance: orbit.distance + back })));
    q.set("target", vec(orbit.target));
    q.set("up", "0,1,0");
  }
  if (orthographic()) {
    q.set("projection", "orthographic");
    if (!state.view) q.set("ortho_height", vec([orthoHeight(state.orbit)]));
  }
  if ($("#transparent").checked) q.set("background", "transparent");  // every image mode has an alpha
  if ($("#mode").value !== "shaded") return q;  // the other modes cast camera rays only
  if ($("#sun").checked) q.append("light", vec(sunDirection()));
  if ($("#point").checked) q.append("point_light", $("#point-position").value.trim());
  if ($("#shadows").checked) q.set("shadows", "true");
  if (+$("#ao").value > 0) q.set("ao", $("#ao").value);
  if (deadline && +$("#ao").value > 0) q.set("deadline_effects", "true");
  if (+$("#fog").value > 0) q.set("fog", $("#fog").value);
  if (!$("#smooth").checked) q.set("smooth", "false");
  return q;
}

// ---- frames ------------------------------------------------------------------------------------
// Three kinds of frame, all the frame's full size: "drag" (while the camera moves: the requested
// resolution as a ceiling, under DRAG_DEADLINE_MS), "step" (a coarser resolution on the way to the
// chosen one, after an upload) and "final" (the chosen resolution, no deadline). At most one frame
// in flight while dragging (the newest camera goes next); any other frame aborts whatever is in
// flight; a response older than the newest request is dropped.
const frames = { seq: 0, inflight: null, again: false, slowTimer: 0, progression: null, size: null };

function requestFrame(drag = false) {
  if (!state.mesh || !state.orbit) return;
  endProgression();  // a new camera or scene: its own frames from here on
  if (drag && frames.inflight) {
    frames.again = true;
    return;
  }
  frames.again = false;
  send(drag ? { kind: "drag", deadline: DRAG_DEADLINE_MS } : { kind: "final" });
}

// A fresh mesh's first frames, coarse to fine (FIRST_RESOLUTION, then the chosen resolution), each
// sent once the one before is shown; `next` is the index of the one on its way.
function requestProgressively() {
  if (!state.mesh || !state.orbit) return;
  const chosen = +$("#resolution").value;
  const ladder = firstResolution() < chosen ? [firstResolution(), chosen] : [chosen];
  frames.again = false;
  frames.progression = { ladder, next: 0 };
  sendStep(frames.progression);
}

function sendStep(progression) {
  const { ladder, next } = progression;
  showProgress(progression);
  const last = next === ladder.length - 1;
  send(last ? { kind: "final" } : { kind: "step", resolution: ladder[next] }, () => {
    if (frames.progression !== progression) return;  // it ended while this frame was on its way
    progression.next++;
    last ? showProgress(progression) : sendStep(progression);
  });
}

function endProgression() {
  frames.progression = null;
  $("#frame-progress").hidden = true;
}

// The progression's resolutions, each "done", "current" (on its way) or "due"; all done stays shown
// until the next frame of another kind.
function showProgress({ ladder, next }) {
  const box = $("#frame-progress");
  box.replaceChildren(...ladder.flatMap((r, i) => {
    const step = cell("span", `${r}³`);
    step.dataset.state = i < next ? "done" : i === next ? "current" : "due";
    return i ? [" → ", step] : [step];
  }));
  box.hidden = false;
}

// Sends one frame; `shown` runs once it is on the page (not if it failed or was overtaken).
function send(options, shown = () => {}) {
  if (frames.inflight) frames.inflight.abort();
  const seq = ++frames.seq;
  const controller = new AbortController();
  frames.inflight = controller;
  loadFrame(seq, controller.signal, options).then((ok) => {
    if (frames.inflight === controller) frames.inflight = null;
    if (ok) shown();
    if (frames.again && !frames.inflight) requestFrame(true);
  });
}

function setBusy(busy) {
  $("#frame").dataset.state = busy ? "busy" : "idle";
  clearTimeout(frames.slowTimer);
  if (busy) {
    frames.slowTimer = setTimeout(() => {
      $("#frame-info").textContent = "a cold server compiles its kernels first; this can take a while";
    }, SLOW_HINT_MS);
  }
}

// True once the frame is shown.
async function loadFrame(seq, signal, { kind, resolution, deadline }) {
  const [width, height] = frameSize();
  frames.size = `${width}x${height}`;
  const url = `/meshes/${encodeURIComponent(state.mesh.id)}/frame?${frameQuery(width, height, resolution, deadline)}`;
  setBusy(true);
  try {
    const response = await api(url, { signal });
    const blob = await response.blob();
    if (seq !== frames.seq) return false;  // aborted too late to stop the body: a newer frame is coming
    showFrame(blob, url, kind, response.headers);
    clearError("frame");
    return true;
  } catch (error) {
    if (error.name !== "AbortError" && seq === frames.seq) showError("frame", error, "The frame could not be rendered");
    return false;
  } finally {
    if (seq === frames.seq) setBusy(false);
  }
}

function showFrame(blob, url, kind, headers) {
  const old = img.src;
  img.src = URL.createObjectURL(blob);
  if (old) URL.revokeObjectURL(old);
  img.dataset.url = url;
  img.dataset.kind = kind;
  const q = new URLSearchParams(url.split("?")[1]);
  // the grid the server rendered: under a deadline, a level it chose at or below the one asked for
  const got = headers.get("X-Resolution") || q.get("resolution");
  img.dataset.resolution = got;
  // the checkerboard shows through exactly the frames that have an alpha channel
  $("#frame").classList.toggle("transparent", q.get("background") === "transparent");
  const ms = (name) => `${(+headers.get(name)).toFixed(1)} ms`;
  const deadline = headers.get("X-Deadline-Ms");
  const ao = headers.get("X-AO-Rays");
  const grid = kind === "drag"
    ? `${got}³ of ${q.get("resolution")}³` +
      (deadline ? ` in ${deadline} ms${headers.get("X-Deadline-Met") === "false" ? " (missed)" : ""}` : "") +
      (ao && q.has("ao") && +ao < +q.get("ao") ? `, AO ${ao} of ${q.get("ao")} rays` : "")
    : kind === "step" ? `${got}³, finer to come` : `${got}³`;
  // the surface the answer says it hit (X-Surface): the voxels' while dragging, the menu's after
  const surface = headers.get("X-Surface") || q.get("surface");
  $("#frame-info").textContent = `${q.get("width")}×${q.get("height")} · ${grid} · ${surface} · ` +
    `render ${ms("X-Render-Ms")} · total ${ms("X-Total-Ms")} · ${q.get("structure")} ` +
    `${headers.get("X-Cache") === "hit" ? "from cache" : "built for this frame"}`;
  if (kind !== "final") return;
  $("#frame-stats").textContent = `This frame: ${q.get("structure")} at ${got}³, ` +
    `${(+headers.get("X-Jumps-Mean")).toFixed(2)} jumps per camera ray (max ${headers.get("X-Jumps-Max")}), ` +
    `hit ratio ${(100 * +headers.get("X-Hit-Ratio")).toFixed(1)} %, rays ${headers.get("X-Rays-Primary")} primary` +
    ` + ${headers.get("X-Rays-Shadow")} shadow + ${headers.get("X-Rays-AO")} AO.`;
  markCurrentStructure();
  if (state.statsDue) {
    state.statsDue = false;
    loadStats();
  }
}

// ---- statistics ----------------------------------------------------------------------------------
const STAT_ROWS = [
  ["occupancy memory", (s) => bytes(s.memory_bytes)],
  ["attributes (normals)", (s) => bytes(s.attribute_bytes)],
  // what a contour frame reads besides (2 bytes a voxel); none for a structure built without them
  ["contours", (s) => (s.contour_bytes ? bytes(s.contour_bytes) : "—")],
  ["bits per voxel", (s) => s.bits_per_voxel.toFixed(2)],
  ["build", (s) => (s.build_ms == null ? "—" : `${s.build_ms.toFixed(0)} ms`)],
  ["jumps per ray *", (s) => s.jumps.mean.toFixed(2)],
];
let statsSeq = 0;

function bytes(n) {
  const units = ["B", "KiB", "MiB", "GiB"];
  let i = 0;
  while (n >= 1024 && i < units.length - 1) { n /= 1024; i++; }
  return `${i ? n.toFixed(1) : n} ${units[i]}`;
}

function cell(tag, text, kind) {
  const element = document.createElement(tag);
  element.textContent = text;
  if (kind) element.dataset.kind = kind;
  return element;
}

function statsTable() {
  $("#stats-note").textContent =
    `* mean traversal steps per camera ray of a ${STATS_SIZE[0]}×${STATS_SIZE[1]} frame from the default view.`;
  $("#stats thead tr").replaceChildren(cell("th", ""), ...state.kinds.map((kind) => cell("th", kind, kind)));
  $("#stats tbody").replaceChildren(...STAT_ROWS.map(([label]) => {
    const row = document.createElement("tr");
    row.append(cell("td", label), ...state.kinds.map((kind) => cell("td", "…", kind)));
    return row;
  }));
}

function markCurrentStructure() {
  const kind = $("#structure").value;
  document.querySelectorAll("#stats [data-kind]").forEach((cell) => {
    cell.classList.toggle("current", cell.dataset.kind === kind);
  });
}

async function loadStats() {
  const seq = ++statsSeq;
  const mesh = state.mesh;
  const resolution = $("#resolution").value;
  statsTable();
  markCurrentStructure();
  $("#stats-title").textContent = `Statistics: ${mesh.name} at ${resolution}³`;
  await Promise.all(state.kinds.map(async (kind) => {
    const q = new URLSearchParams({ structure: kind, resolution, width: STATS_SIZE[0], height: STATS_SIZE[1] });
    const cells = [...document.querySelectorAll(`#stats tbody td[data-kind="${kind}"]`)];
    try {
      const report = await (await api(`/meshes/${encodeURIComponent(mesh.id)}/stats?${q}`)).json();
      if (seq !== statsSeq) return;
      const stats = report.structures[kind];
      STAT_ROWS.forEach(([, value], i) => { cells[i].textContent = value(stats); });
      $("#stats-title").textContent = `Statistics: ${mesh.name} at ${resolution}³, ${report.voxels.toLocaleString("en")} voxels`;
    } catch (error) {
      if (seq !== statsSeq) return;
      cells.forEach((cell) => { cell.textContent = "—"; cell.title = error.message; });
    }
  }));
}

// ---- meshes ------------------------------------------------------------------------------------
// Lists the meshes; selects `select` (else the first) unless `choose` is false (the one shown stays).
async function loadMeshes(select, choose = true) {
  try {
    const meshes = await (await api("/meshes")).json();
    clearError("meshes");
    const list = $("#mesh-list");
    list.replaceChildren(...meshes.map((m) => {
      const li = document.createElement("li");
      const button = document.createElement("button");
      button.type = "button";
      button.dataset.id = m.id;
      button.setAttribute("aria-pressed", "false");
      button.innerHTML = '<span class="name"></span><span class="meta"></span>';
      button.querySelector(".name").textContent = m.name;
      button.querySelector(".meta").textContent = `${m.triangles.toLocaleString("en")} tri${m.builtin ? " · sample" : ""}`;
      button.addEventListener("click", () => selectMesh(m));
      li.append(button);
      return li;
    }));
    if (!choose) return markMesh();
    const chosen = meshes.find((m) => m.id === select) || meshes[0];
    if (chosen) selectMesh(chosen);
  } catch (error) {
    showError("meshes", error, "The meshes could not be listed");
  }
}

function markMesh() {
  document.querySelectorAll("#mesh-list button").forEach((b) => {
    b.setAttribute("aria-pressed", String(b.dataset.id === state.mesh?.id));
  });
}

// Shows `mesh` from the default camera; `fresh` (just uploaded): its first frames progressively.
function selectMesh(mesh, fresh = false) {
  state.mesh = mesh;
  markMesh();
  const [lo, hi] = mesh.bounds;
  const extent = sub(hi, lo);
  // A point light above and in front of the model, a starting point the user can edit.
  const above = [0.3 * extent[0], 0.9 * extent[1] + 0.2 * length(extent), 0.6 * extent[2]];
  $("#point-position").value = vec(add(scale(add(lo, hi), 0.5), above), 3);
  state.statsDue = true;
  frameMesh();
  fresh ? requestProgressively() : requestFrame();
  remember();
}

function frameMesh() {
  state.view = null;
  markView();
  state.orbit = framing(state.mesh.bounds, +$("#fov").value);
}

function resetView() {
  if (!state.mesh) return;
  frameMesh();
  requestFrame();
}

// The first frame's resolution of a fresh upload (requestProgressively's first step).
const firstResolution = () => Math.min(FIRST_RESOLUTION, +$("#resolution").value);

async function upload(file) {
  const body = new FormData();
  body.append("file", file, file.name);
  $("#frame-info").textContent = `uploading ${file.name}…`;
  // the server builds the first frame's structure as it answers; that frame's request joins it
  const prepare = new URLSearchParams({ prepare: firstResolution(), prepare_structure: $("#structure").value });
  try {
    const info = await (await api(`/meshes?${prepare}`, { method: "POST", body })).json();
    clearError("upload");
    // the answer is the mesh's MeshInfo: shown at once, the list refreshed beside its first frame
    selectMesh(info, true);
    await loadMeshes(info.id, false);
  } catch (error) {
    showError("upload", error, `Upload of ${file.name} failed`);
  }
}

// The chosen mesh, structure, resolution and mode live in the address, so a reload or a link keeps them.
function remember() {
  const q = new URLSearchParams(location.search);
  if (state.mesh) q.set("mesh", state.mesh.id);
  for (const name of ["structure", "resolution", "mode", "surface"]) q.set(name, $(`#${name}`).value);
  history.replaceState(null, "", `?${q}`);
}

// ---- orbit, pan, zoom --------------------------------------------------------------------------
const pointers = new Map();  // pointerId -> last {x, y}
let wheelTimer = 0;

function orbitBy(dx, dy) {
  const o = state.orbit;
  o.azimuth -= dx * 0.01;
  o.elevation = Math.max(-MAX_ELEVATION, Math.min(MAX_ELEVATION, o.elevation + dy * 0.01));
}

function panBy(dx, dy) {
  const o = state.orbit;
  const { right, up } = screenAxes(o);
  const perPixel = (2 * o.distance * Math.tan((+$("#fov").value * Math.PI) / 360)) / frameSize()[1];
  o.target = add(o.target, add(scale(right, -dx * perPixel), scale(up, dy * perPixel)));
}

function zoomBy(factor) {
  state.orbit.distance *= factor;
}

function onPointerDown(event) {
  if (!state.orbit) return;
  event.preventDefault();
  $("#frame").setPointerCapture(event.pointerId);
  pointers.set(event.pointerId, { x: event.clientX, y: event.clientY });
}

function onPointerMove(event) {
  const last = pointers.get(event.pointerId);
  if (!last) return;
  const now = { x: event.clientX, y: event.clientY };
  const dx = now.x - last.x;
  const dy = now.y - last.y;
  if (dx || dy) leaveView();
  if (pointers.size === 1) {
    const pan = event.shiftKey || event.ctrlKey || (event.buttons & 6) !== 0;  // right or middle button
    pan ? panBy(dx, dy) : orbitBy(dx, dy);
  } else {
    // two fingers: the other finger stays put for this event; the gap's ratio zooms, its midpoint pans
    const other = [...pointers].find(([id]) => id !== event.pointerId)[1];
    const before = Math.hypot(last.x - other.x, last.y - other.y);
    const after = Math.hypot(now.x - other.x, now.y - other.y);
    if (before > 0 && after > 0) zoomBy(before / after);
    panBy(dx / 2, dy / 2);
  }
  pointers.set(event.pointerId, now);
  if (dx || dy) requestFrame(true);
}

function onPointerUp(event) {
  if (!pointers.delete(event.pointerId)) return;
  if (pointers.size === 0) requestFrame();
}

function onWheel(event) {
  if (!state.orbit) return;
  event.preventDefault();
  leaveView();
  zoomBy(Math.exp(Math.max(-100, Math.min(100, event.deltaY)) * 0.002));
  requestFrame(true);
  clearTimeout(wheelTimer);
  wheelTimer = setTimeout(() => requestFrame(), FULL_AFTER_WHEEL_MS);
}

// ---- drag and drop of files onto the page ------------------------------------------------------
let dragDepth = 0;
const carriesFiles = (event) => [...(event.dataTransfer?.types || [])].includes("Files");

function wireDropTarget() {
  document.addEventListener("dragenter", (e) => {
    if (!carriesFiles(e)) return;
    dragDepth++;
    $("#drop-overlay").hidden = false;
  });
  document.addEventListener("dragleave", (e) => {
    if (carriesFiles(e) && --dragDepth <= 0) $("#drop-overlay").hidden = true;
  });
  document.addEventListener("dragover", (e) => {
    if (carriesFiles(e)) e.preventDefault();  // without it the browser would open the file
  });
  document.addEventListener("drop", (e) => {
    if (!carriesFiles(e)) return;
    e.preventDefault();
    dragDepth = 0;
    $("#drop-overlay").hidden = true;
    const file = e.dataTransfer.files[0];
    if (file) upload(file);
  });
}

// ---- start -------------------------------------------------------------------------------------
function wireControls() {
  const frame = $("#frame");
  frame.addEventListener("pointerdown", onPointerDown);
  frame.addEventListener("pointermove", onPointerMove);
  frame.addEventListener("pointerup", onPointerUp);
  frame.addEventListener("pointercancel", onPointerUp);
  frame.addEventListener("wheel", onWheel, { passive: false });
  frame.addEventListener("contextmenu", (e) => e.preventDefault());  // right-drag pans

  const outputs = {
    fov: (v) => `${v}°`, "sun-azimuth": (v) => `${v}°`, "sun-elevation": (v) => `${v}°`,
    ao: (v) => (+v ? v : "off"), fog: (v) => (+v ? v : "off"),
  };
  for (const [id, text] of Object.entries(outputs)) {
    $(`#${id}`).addEventListener("input", (e) => { $(`#${id}-value`).textContent = text(e.target.value); });
  }
  for (const id of ["structure", "mode", "surface", "fov", "sun", "sun-azimuth", "sun-elevation", "point", "point-position",
                    "shadows", "ao", "fog", "smooth", "transparent"]) {
    $(`#${id}`).addEventListener("change", () => { remember(); requestFrame(); });
  }
  $("#mode").addEventListener("change", () => $("#effects").classList.toggle("inactive", $("#mode").value !== "shaded"));
  $("#resolution").addEventListener("change", () => { state.statsDue = true; remember(); requestFrame(); });
  $("#reset-view").addEventListener("click", resetView);
  $("#orthographic").addEventListener("change", () => {
    // a named view stays one (the server frames it in the new projection); an orbit keeps its
    // camera, its distance giving the orthographic frame's height (orthoHeight)
    if (state.view) state.orbit = viewOrbit(state.view);
    requestFrame();
  });
  $("#upload").addEventListener("change", (e) => {
    if (e.target.files[0]) upload(e.target.files[0]);
    e.target.value = "";  // the same file again is a new choice
  });
  $("#error-close").addEventListener("click", () => { $("#error").hidden = true; errorSource = null; });
  $("#token").value = localStorage.getItem(TOKEN_KEY) || "";
  $("#token-form").addEventListener("submit", (e) => {
    e.preventDefault();
    const token = $("#token").value.trim();
    token ? localStorage.setItem(TOKEN_KEY, token) : localStorage.removeItem(TOKEN_KEY);
    loadMeshes(state.mesh?.id || new URLSearchParams(location.search).get("mesh"));
  });
  let resizeTimer = 0;
  // a frame again only for a size the last one asked was not: the observer also reports the
  // frame's size when it starts observing, which asked the page's first frame a second time
  // (aborting the first in flight)
  new ResizeObserver(() => {
    clearTimeout(resizeTimer);
    resizeTimer = setTimeout(() => {
      if (frames.size !== frameSize().join("x")) requestFrame();
    }, 150);
  }).observe(frame);
  wireDropTarget();
}

async function start() {
  const asked = new URLSearchParams(location.search);
  const schema = await frameParameters();
  const pick = (name) => (schema[name] && schema[name].enum ? schema[name] : FALLBACK[name]);
  const structure = pick("structure");
  const mode = pick("mode");
  const surface = pick("surface");
  const res = schema.resolution && schema.resolution.maximum ? schema.resolution : FALLBACK.resolution;
  const resolutions = [];
  for (let r = res.minimum; r <= res.maximum; r *= 2) resolutions.push(r);
  state.kinds = structure.enum;
  setOptions($("#structure"), structure.enum, asked.get("structure") || structure.default);
  setOptions($("#mode"), mode.enum, asked.get("mode") || mode.default);
  setOptions($("#surface"), surface.enum, asked.get("surface") || surface.default);
  setOptions($("#resolution"), resolutions, asked.get("resolution") || res.default, (r) => `${r}³`);
  const views = (schema.view?.anyOf || []).find((s) => s.enum)?.enum || FALLBACK.view.enum;
  $("#views").replaceChildren(...views.filter((v) => v in VIEWS).map((v) => {
    const button = document.createElement("button");
    button.type = "button";
    button.textContent = v;
    button.dataset.view = v;
    button.setAttribute("aria-pressed", "false");
    button.addEventListener("click", () => showView(v));
    return button;
  }));
  $("#effects").classList.toggle("inactive", $("#mode").value !== "shaded");
  statsTable();
  wireControls();
  if (localStorage.getItem(TOKEN_KEY)) $("#auth").hidden = false;
  await loadMeshes(asked.get("mesh"));
}

start();

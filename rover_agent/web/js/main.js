// The operator app: wires the map, the drawing, the swarm view and the websocket together.

import * as api from './api.js';
import { Drawing, downloadBlob, saveFile } from './drawing.js';
import { OperatorPosition } from './feedback.js';
import { drawBase, loadField } from './field.js';
import { StageInput } from './input.js';
import { mapInsets, openSheet } from './layout.js';
import { FieldMap } from './map.js';
import { drawMarkers } from './markers.js';
import { closesDraft, drawDraft, obstacleAt } from './obstacles.js';
import { COVERAGE_RGB, TARGET_RGB, drawGrid, gridCanvas } from './overlay.js';
import { fieldPicture } from './picture.js';
import { MetricPlot } from './plot.js';
import { Swarm, drawSwarm, renderRoverTable, teamColor } from './swarm.js';
import { Link } from './ws.js';

const $ = (sel) => document.querySelector(sel);
const TEAM_KEY = 'rover-agent.team';
const CONFIRM_MS = 3000;

const state = {
  field: null,
  mode: 'attract',
  kind: 'ee',
  team: new URLSearchParams(location.search).get('team') || localStorage.getItem(TEAM_KEY) || '',
  selfTeam: null,
  markers: [],
  pending: new Map(), // marker id -> {x, y} or null (removed), until a snapshot shows it
  command: null,
  targetVersion: null,
  target: null, // {version, canvas}
  coverage: null,
  dragging: null,
  everOpen: false,
  obstacles: [], // [{id, polygon}] in force, from the rover's snapshots
  obstaclesKey: '',
  draft: [], // corners [x, y] (field metres) of the building being drawn
};

const drawing = new Drawing();
const swarm = new Swarm();
const plot = new MetricPlot($('#plot'));
const link = new Link(`${location.protocol === 'https:' ? 'wss' : 'ws'}://${location.host}/ws`, api.token.get);
let operator = null;
let input = null;

// ------------------------------------------------------------------ the map and its layers

let fieldMap = null;
const layers = {}; // base (grid, buildings, target, coverage), ink (the drawing), live (markers, rovers)
let view = null;

function onView(v) {
  view = v;
  const box = $('#field').style;
  box.left = `${v.x}px`;
  box.top = `${v.y}px`;
  box.width = `${v.w}px`;
  box.height = `${v.h}px`;
  if (!layers.live) return;
  redrawBase();
  redrawInk(input ? input.activeStrokes() : []);
  redrawLive();
}

function redrawBase() {
  const l = layers.base;
  if (!l || !view) return;
  l.ctx.clearRect(0, 0, l.w, l.h);
  drawBase(l.ctx, view, { plain: !fieldMap.hasBaseMap });
  if ($('#show-target').checked && state.target) drawGrid(l.ctx, state.target.canvas, view);
  if ($('#show-coverage').checked && state.coverage) drawGrid(l.ctx, state.coverage, view);
}

function redrawInk(active = []) {
  const l = layers.ink;
  if (!l || !view) return;
  drawing.render(l.ctx, view, l.w, l.h, drawing.strokes.concat(active));
}

let livePending = false;
function redrawLive(dragging = state.dragging) {
  state.dragging = dragging;
  if (livePending) return;
  livePending = true;
  requestAnimationFrame(() => {
    livePending = false;
    const l = layers.live;
    if (!l || !view) return;
    const ctx = l.ctx;
    ctx.clearRect(0, 0, l.w, l.h);
    drawMarkers(ctx, state.markers, view, state.dragging);
    drawDraft(ctx, state.draft, view);
    drawSwarm(ctx, swarm, view, state.team);
    const op = operator && operator.xy;
    if (op) {
      ctx.strokeStyle = '#000';
      ctx.lineWidth = 3;
      ctx.beginPath();
      ctx.arc(...view.toPx(...op), 12, 0, Math.PI * 2);
      ctx.stroke();
    }
  });
}

// The field is fitted into what the bars over the map leave free.
function layout() {
  if (!fieldMap) return;
  const insets = mapInsets();
  fieldMap.map.invalidateSize({ pan: false });
  fieldMap.setInsets(insets);
}

// ------------------------------------------------------------------ messages to the operator

function banner(text, askToken = false) {
  $('#banner').hidden = !text;
  $('#banner-text').textContent = text || '';
  $('#token-form').hidden = !askToken;
  requestAnimationFrame(layout);
}

let resultTimer = null;
function result(text, ok) {
  const el = $('#deploy-result');
  el.textContent = text;
  el.className = ok ? 'ok' : 'error';
  // On a phone the line is a note over the map: it fades once read.
  clearTimeout(resultTimer);
  resultTimer = setTimeout(() => el.classList.add('old'), 8000);
}

function onLinkState(s, detail) {
  const pill = $('#link-state');
  pill.dataset.state = s;
  pill.textContent = { open: 'connected', connecting: 'connecting…', closed: 'disconnected',
                       unauthorized: 'not authorized' }[s];
  if (s === 'open') {
    state.everOpen = true;
    banner('');
  } else if (s === 'unauthorized') {
    banner(api.token.get()
      ? `The operator token was refused (${detail || 'wrong token'}). Enter the right one to control the swarm.`
      : 'No operator token: enter it to control the swarm. The map shows the swarm read-only.', true);
  } else if (s === 'closed') {
    banner('Disconnected from the rover — reconnecting…');
  }
}

// ------------------------------------------------------------------ state from the rover

function onSnapshot(doc) {
  state.lastData = performance.now();
  swarm.update(doc);
  state.markers = withPending(doc.markers || []);
  setObstacles(doc);
  const me = doc.rover || doc;
  setSelfTeam(me.team);
  setCommand(doc.command);
  const tv = doc.target ? doc.target.version : null;
  plot.add(tv, doc.metric && doc.metric.normalized);
  setBasisNote(doc.metric, doc.team_size);
  if (tv !== state.targetVersion) {
    state.targetVersion = tv;
    refreshTarget();
  }
  renderRoverTable($('#rovers tbody'), swarm);
  $('#rover-count').textContent = `(${swarm.rovers.size})`;
  refreshTeams();
  redrawLive();
}

// A team larger than the rovers' basis resolves can settle into a lattice of visits the metric
// does not see (its plot then looks converged while the coverage is patchy): say what K it needs,
// or, past what a message carries (K_max), how large its teams may be.
function setBasisNote(metric, teamSize) {
  const K = metric ? metric.K : null;
  const need = metric ? metric.K_for_team : null;
  const most = metric ? metric.K_max : null;
  const note = $('#basis-note');
  note.hidden = !(K != null && need != null && need > K);
  if (note.hidden) return;
  const finer = 'finer than that, the metric cannot see how evenly they cover.';
  if (most != null && need > most) {
    const largest = metric.largest_team;
    note.textContent = `A team of ${teamSize} needs K = ${need}, more than a rover's messages carry (${most}): `
      + `run it as teams of at most ${largest}; ${finer}`;
  } else {
    note.textContent = `A team of ${teamSize} needs K = ${need} on every rover (they use ${K}): ${finer}`;
  }
}

// The live building list: the map (and the eyes-up vibration, which reads
// field.obstacles) follows every edit, whichever rover or operator made it.
function setObstacles(doc) {
  const items = doc.obstacle_set ? doc.obstacle_set.items
    : (doc.obstacles || []).map((polygon, i) => ({ id: null, polygon, index: i }));
  const key = JSON.stringify(items);
  if (key === state.obstaclesKey) return;
  state.obstaclesKey = key;
  state.obstacles = items;
  state.field.obstacles = items.map((o) => o.polygon);
  redrawBase();
}

// A marker the operator just moved or removed stays where the operator left it until the
// rover's snapshots agree (or a few seconds pass), so it does not jump back meanwhile.
function withPending(markers) {
  const now = performance.now();
  for (const [id, p] of state.pending) {
    const m = markers.find((o) => o.id === id);
    const done = p.removed ? !m : m && Math.hypot(m.x - p.x, m.y - p.y) < 0.5;
    if (done || now > p.until) state.pending.delete(id);
  }
  return markers.flatMap((m) => {
    const p = state.pending.get(m.id);
    if (!p) return [m];
    return p.removed ? [] : [{ ...m, x: p.x, y: p.y }];
  });
}

function onMessage(msg) {
  if (msg.type === 'snapshot') onSnapshot(msg);
  else if (msg.type === 'reconstruction' && msg.data) {
    state.coverage = gridCanvas(msg, COVERAGE_RGB);
    if ($('#show-coverage').checked) redrawBase();
  }
}

async function refreshTarget() {
  try {
    const doc = await api.getJSON('/api/target');
    state.target = doc.grid && doc.grid.data ? { version: doc.version, canvas: gridCanvas(doc.grid, TARGET_RGB) } : null;
  } catch {
    state.target = null;
  }
  redrawBase();
}

async function refreshCoverage() {
  try {
    const rec = await api.getJSON('/api/reconstruction');
    if (rec.data) state.coverage = gridCanvas(rec, COVERAGE_RGB);
  } catch { /* shown on the next push */ }
}

function setCommand(cmd) {
  state.command = cmd;
  const pill = $('#command-state');
  pill.dataset.command = cmd || '';
  pill.textContent = { run: 'RUNNING', stop: 'STOPPED', recall: 'RECALLING' }[cmd] || cmd || '–';
}

function setSelfTeam(team) {
  if (!team || team === state.selfTeam) return;
  state.selfTeam = team;
  if (!state.team) state.team = team;
  refreshTeams();
}

function refreshTeams() {
  const sel = $('#team');
  const teams = [...new Set([state.selfTeam, state.team, ...swarm.teams()].filter(Boolean))].sort();
  const have = [...sel.options].map((o) => o.value);
  if (teams.join() !== have.join()) {
    sel.replaceChildren(...teams.map((t) => new Option(t, t)));
  }
  sel.value = state.team;
  sel.style.borderLeft = `8px solid ${teamColor(state.team)}`;
}

// While the websocket is not open (no or wrong token, reconnecting) the map stays live
// from the open REST reads.
async function poll() {
  if (!link.open) {
    try {
      onSnapshot(await api.getJSON('/api/status'));
      if (link.state === 'closed') banner('Disconnected from the rover\'s live channel — reconnecting…');
    } catch {
      if (link.state !== 'unauthorized') banner('Disconnected from the rover — reconnecting…');
    }
  }
  setTimeout(poll, 1000);
}

async function pollDetections() {
  try {
    const doc = await api.getJSON('/api/detections');
    const rows = (doc.detections || []).slice(-50).reverse().map((d) => {
      const tr = document.createElement('tr');
      for (const t of [d.tag_id, d.kind, `${d.x.toFixed(1)}, ${d.y.toFixed(1)} m`, d.detector]) {
        const td = document.createElement('td');
        td.textContent = t;
        tr.append(td);
      }
      return tr;
    });
    $('#detections tbody').replaceChildren(...rows);
  } catch { /* kept until the next poll */ }
  setTimeout(pollDetections, 3000);
}

// ------------------------------------------------------------------ actions

// Over the websocket when it is open, else over REST with the bearer token.
function act(wsType, wsBody, method, path, restBody) {
  return link.open ? link.request(wsType, wsBody) : api.send(method, path, restBody);
}

async function deploy() {
  if (drawing.empty) {
    result('Nothing to deploy: draw an attract or repel region first.', false);
    return;
  }
  const { width, height } = state.field.grid;
  const target = { drawing: drawing.rasterize(width, height) };
  if (!target.drawing.attract && !target.drawing.repel) {
    result('Nothing to deploy: the strokes are all erased.', false);
    return;
  }
  if (state.team) target.team = state.team;
  result('Deploying…', true);
  try {
    const ack = await act('deploy', { target }, 'PUT', '/api/target', target);
    result(`Deployed: target version ${ack.version}${state.team ? ` for team ${state.team}` : ''}`, true);
    state.targetVersion = null; // the next snapshot fetches the new target
  } catch (e) {
    result(`Deploy refused: ${e.message}`, false);
  }
}

async function command(kind) {
  try {
    const ack = await act(kind, {}, 'POST', `/api/commands/${kind}`);
    result(`${kind.toUpperCase()} sent (version ${ack.version})`, true);
    // Shown at once; the next snapshot confirms it (without the vocabulary, it alone shows it).
    if (vocabulary) setCommand(vocabulary.command_kind_after[kind]);
  } catch (e) {
    result(`${kind.toUpperCase()} refused: ${e.message}`, false);
  }
}

function obstacleHint(text, ok = true) {
  result(text, ok);
}

async function finishObstacle() {
  const polygon = state.draft;
  state.draft = [];
  redrawLive();
  try {
    const ack = await act('obstacle', { action: 'add', polygon }, 'POST', '/api/obstacles', { polygon });
    obstacleHint(`Building ${ack.obstacle_id} added (obstacle set version ${ack.version})`);
  } catch (e) {
    obstacleHint(`Building refused: ${e.message}`, false);
  }
}

async function removeObstacle(o) {
  if (!o.id) {
    obstacleHint('This building has no id yet; try again in a moment.', false);
    return;
  }
  try {
    const ack = await act('obstacle', { action: 'remove', obstacle_id: o.id }, 'DELETE',
      `/api/obstacles/${encodeURIComponent(o.id)}`);
    obstacleHint(`Building ${o.id} removed (obstacle set version ${ack.version})`);
  } catch (e) {
    obstacleHint(`Removing ${o.id} refused: ${e.message}`, false);
  }
}

async function markerChange(doc, rest) {
  try {
    await act('marker', doc, ...rest);
  } catch (e) {
    result(`Marker refused: ${e.message}`, false);
  }
}

const app = {
  get mode() { return state.mode; },
  get kind() { return state.kind; },
  get field() { return state.field; },
  get map() { return fieldMap; },
  view: () => view,
  drawing,
  // A fraction of the field's width: the slider's share of it when the map is fitted, as
  // wide on screen whatever the zoom (so zooming in draws finer).
  brushWidth: () => Number($('#brush').value) / 100 / fieldMap.zoomFactor,
  touched: () => openSheet(null),
  markers: () => state.markers,
  operatorXY: () => (operator ? operator.xy : null),
  placeMarker: (kind, x, y) => markerChange({ action: 'add', kind, x, y }, ['POST', '/api/markers', { kind, x, y }]),
  moveMarker: (m, x, y) => {
    state.pending.set(m.id, { x, y, until: performance.now() + 3000 });
    state.markers = withPending(state.markers);
    markerChange({ action: 'add', kind: m.kind, x, y, marker_id: m.id },
      ['POST', '/api/markers', { kind: m.kind, x, y, id: m.id }]);
  },
  removeMarker: (m) => {
    state.pending.set(m.id, { removed: true, until: performance.now() + 3000 });
    state.markers = withPending(state.markers);
    redrawLive();
    markerChange({ action: 'remove', marker_id: m.id }, ['DELETE', `/api/markers/${encodeURIComponent(m.id)}`]);
  },
  eyesUpDone: (strokes) => {
    if (!strokes.length) {
      result('Eyes-up: no region shaded.', false);
      return;
    }
    for (const s of strokes) drawing.add(s);
    deploy();
  },
  obstacleAt: (x, y) => obstacleAt(state.obstacles, [x, y]),
  obstacleTap: (x, y, p, double) => {
    if ((double && state.draft.length >= 3) || closesDraft(state.draft, p.view, p.px, p.py)) {
      finishObstacle();
      return;
    }
    if (double) return; // its first tap placed this corner already
    state.draft.push([x, y]);
    obstacleHint(state.draft.length < 3 ? `Building: corner ${state.draft.length}; tap the next one`
      : 'Building: tap the first corner or double-tap to finish');
    redrawLive();
  },
  removeObstacle,
  eyesUpState: (text) => {
    const el = $('#eyesup-state');
    el.hidden = !text;
    el.textContent = text;
  },
  redrawInk,
  redrawLive,
};

function setMode(mode) {
  state.mode = mode;
  for (const b of document.querySelectorAll('#modes button')) b.setAttribute('aria-pressed', b.dataset.mode === mode);
  $('#marker-kinds').hidden = mode !== 'markers';
  state.draft = [];
  if (mode === 'obstacles') obstacleHint('Building: tap its corners; long-press a building to delete it');
  redrawLive();
  input.resetEyesUp();
  app.eyesUpState(mode === 'eyesup' ? 'Double-tap to start a region' : '');
  if (mode === 'eyesup') operator.start();
  $('#tools-toggle').textContent = document.querySelector(`#modes [data-mode=${mode}]`).textContent;
  if (mode !== 'markers') openSheet(null);
}

// A dangerous button acts on its second tap within CONFIRM_MS.
function confirmed(button, action) {
  let timer = null;
  const label = button.textContent;
  button.addEventListener('click', () => {
    if (button.classList.contains('armed')) {
      clearTimeout(timer);
      button.classList.remove('armed');
      button.textContent = label;
      action();
      return;
    }
    button.classList.add('armed');
    button.textContent = button.dataset.confirm;
    timer = setTimeout(() => {
      button.classList.remove('armed');
      button.textContent = label;
    }, CONFIRM_MS);
  });
}

async function exportPng() {
  const c = fieldPicture({ field: state.field, image: fieldMap.imageElement(), target: state.target?.canvas,
                           drawing, markers: state.markers, swarm, team: state.team });
  const version = state.target ? state.target.version : 'none';
  c.toBlob((blob) => downloadBlob(blob, `target-v${version}.png`), 'image/png');
}

async function loadDrawing(file) {
  try {
    const doc = JSON.parse(await file.text());
    if (doc.format !== 'rover-agent-drawing') throw new Error('not a rover-agent drawing file');
    drawing.load(doc);
    result(`Loaded ${file.name} (${drawing.strokes.length} strokes)`, true);
  } catch (e) {
    result(`Could not load ${file.name}: ${e.message}`, false);
  }
}

function wire() {
  $('#tools-toggle').addEventListener('click', () => openSheet(document.body.dataset.sheet === 'tools' ? null : 'tools'));
  $('#panel-toggle').addEventListener('click',
    () => openSheet(document.body.dataset.sheet === 'panels' ? null : 'panels', () => plot.draw()));
  $('#panel-close').addEventListener('click', () => openSheet(null));
  $('#zoom-in').addEventListener('click', () => fieldMap.zoomBy(1));
  $('#zoom-out').addEventListener('click', () => fieldMap.zoomBy(-1));
  $('#zoom-fit').addEventListener('click', () => fieldMap.fit());
  for (const b of document.querySelectorAll('#modes button')) b.addEventListener('click', () => setMode(b.dataset.mode));
  for (const b of document.querySelectorAll('#marker-kinds button')) {
    b.addEventListener('click', () => {
      state.kind = b.dataset.kind;
      for (const o of document.querySelectorAll('#marker-kinds button')) o.setAttribute('aria-pressed', o === b);
    });
  }
  $('#undo').addEventListener('click', () => {
    if (state.mode === 'obstacles' && state.draft.length) {
      state.draft.pop();
      redrawLive();
    } else {
      drawing.undo();
    }
  });
  $('#clear').addEventListener('click', () => drawing.clear());
  $('#deploy').addEventListener('click', deploy);
  confirmed($('#stop-all'), () => command('stop'));
  confirmed($('#recall-all'), () => command('recall'));
  $('#resume').addEventListener('click', () => command('resume'));
  $('#team').addEventListener('change', (e) => {
    state.team = e.target.value;
    localStorage.setItem(TEAM_KEY, state.team);
    if (state.selfTeam && state.team !== state.selfTeam) {
      result(`This rover is in team ${state.selfTeam}: it declines targets for team ${state.team}. `
        + `Open the app on a rover of team ${state.team} to steer it.`, false);
    }
    refreshTeams();
    redrawLive();
  });
  $('#show-target').addEventListener('change', redrawBase);
  $('#show-coverage').addEventListener('change', async () => {
    if (!state.coverage) await refreshCoverage();
    redrawBase();
  });
  $('#save').addEventListener('click', () => {
    const doc = { format: 'rover-agent-drawing', version: 1, field: { L1: state.field.L1, L2: state.field.L2 },
                  ...drawing.toJSON() };
    saveFile(doc, `drawing-${new Date().toISOString().slice(0, 19).replace(/[:T]/g, '-')}.json`);
  });
  $('#load').addEventListener('click', () => $('#load-file').click());
  $('#load-file').addEventListener('change', (e) => {
    if (e.target.files[0]) loadDrawing(e.target.files[0]);
    e.target.value = '';
  });
  $('#export').addEventListener('click', exportPng);
  $('#token-form').addEventListener('submit', (e) => {
    e.preventDefault();
    api.token.set($('#token-input').value.trim());
    $('#token-input').value = '';
    link.connect();
  });
  drawing.onchange = () => redrawInk();
  const observer = new ResizeObserver(() => requestAnimationFrame(layout));
  for (const el of [$('#stage'), $('#top'), $('#toolbar')]) observer.observe(el);
  setInterval(() => {
    // What the map shows is old news once nothing has come from the rover for a while.
    document.body.dataset.stale = String(performance.now() - (state.lastData || 0) > 2500);
    plot.draw();
    redrawLive();
  }, 1000);
  // Safari's pinch gestures, which touch-action does not cover there.
  document.addEventListener('gesturestart', (e) => e.preventDefault());
}

// The domain's words as the rover defines them (GET /api/schema): what each command word puts
// in force, marker kinds, limits. The app keeps no copy of its own.
let vocabulary = null;

async function start() {
  try {
    vocabulary = await api.getJSON('/api/schema');
  } catch {
    // unreachable for now: snapshots still show every command in force
  }
  let status = null;
  try {
    status = await api.getJSON('/api/status');
  } catch {
    banner('Disconnected from the rover — reconnecting…');
  }
  state.field = await loadField(status);
  fieldMap = new FieldMap($('#map'), state.field, onView);
  layers.base = fieldMap.addCanvas('base', 410, redrawBase);
  layers.ink = fieldMap.addCanvas('ink', 420, redrawInk);
  layers.live = fieldMap.addCanvas('live', 430, redrawLive);
  $('#field-size').textContent = `${Math.round(state.field.L1)} × ${Math.round(state.field.L2)} m`
    + (state.field.known ? '' : ' (assumed)');
  layout();
  fieldMap.changed();
  if (state.field.located) await fieldMap.loadBaseMap();
  operator = new OperatorPosition(state.field);
  input = new StageInput($('#stage'), app);
  wire();
  if (status) onSnapshot(status);
  try {
    const h = await api.getJSON('/api/metric-history');
    plot.reset(h.target_version, h.points.filter((p) => p.normalized !== null).map((p) => [p.t, p.normalized]));
  } catch { /* the plot fills from snapshots */ }
  layout();
  plot.draw();
  link.onstate = onLinkState;
  link.onmessage = onMessage;
  link.connect();
  poll();
  pollDetections();
  document.body.dataset.ready = '1';
}

start();

// Pointer input on the map: strokes (any number of fingers at once), markers (tap to
// place, drag to move, long-press to delete), buildings (tap the corners, tap the first
// one or double-tap to finish, long-press one to delete) and the eyes-up double-tap regions.

import { featureAt, tone, vibrate } from './feedback.js';
import { markerAt } from './markers.js';

const TAP_MS = 300;
const TAP_PX = 12;
const DOUBLE_TAP_MS = 450;
const DOUBLE_TAP_PX = 48;
const LONG_PRESS_MS = 650;

export class StageInput {
  // app: {mode, kind, brushWidth(), field, size(), drawing, markers(), operatorXY(),
  //       placeMarker(kind, x, y), moveMarker(m, x, y), removeMarker(m), eyesUpDone(strokes),
  //       redrawInk(active), redrawLive(), eyesUpState(text), obstacleAt(x, y),
  //       obstacleTap(x, y, p, double), removeObstacle(o)}
  constructor(el, app) {
    this.el = el;
    this.app = app;
    this.active = new Map(); // pointerId -> gesture
    this.lastTap = null;
    this.shading = false;
    this.regionStrokes = [];
    el.addEventListener('pointerdown', (e) => this.down(e));
    el.addEventListener('pointermove', (e) => this.move(e));
    el.addEventListener('pointerup', (e) => this.up(e, false));
    el.addEventListener('pointercancel', (e) => this.up(e, true));
    el.addEventListener('contextmenu', (e) => e.preventDefault());
  }

  local(e) {
    const r = this.el.querySelector('canvas').getBoundingClientRect();
    const px = e.clientX - r.left;
    const py = e.clientY - r.top;
    return { px, py, u: px / r.width, v: py / r.height, w: r.width, h: r.height };
  }

  metres(p) { return this.app.field.fromUV(clamp(p.u), clamp(p.v)); }

  // Strokes on screen that are not in the drawing yet: fingers still down, and the
  // eyes-up region being shaded.
  activeStrokes() {
    return this.regionStrokes.concat([...this.active.values()].filter((g) => g.stroke).map((g) => g.stroke));
  }

  down(e) {
    if (e.button !== undefined && e.button > 0 && e.pointerType === 'mouse') return;
    e.preventDefault();
    this.el.setPointerCapture(e.pointerId);
    const p = this.local(e);
    const mode = this.app.mode;
    const g = { start: p, t0: performance.now(), moved: false, feature: null };
    if (mode === 'markers') {
      g.marker = markerAt(this.app.markers(), this.app.field, p.w, p.h, p.px, p.py);
      if (g.marker) g.timer = setTimeout(() => this.longPress(e.pointerId), LONG_PRESS_MS);
    } else if (mode === 'obstacles') {
      g.obstacle = this.app.obstacleAt(...this.metres(p));
      if (g.obstacle) g.timer = setTimeout(() => this.longPress(e.pointerId), LONG_PRESS_MS);
    } else if (mode !== 'eyesup' || this.shading) {
      const strokeMode = mode === 'eyesup' ? 'attract' : mode;
      g.stroke = { mode: strokeMode, width: this.app.brushWidth(), points: [[clamp(p.u), clamp(p.v)]] };
    }
    this.active.set(e.pointerId, g);
    if (mode === 'eyesup') this.feel(g, p);
    this.app.redrawInk(this.activeStrokes());
  }

  move(e) {
    const g = this.active.get(e.pointerId);
    if (!g) return;
    e.preventDefault();
    const events = typeof e.getCoalescedEvents === 'function' ? e.getCoalescedEvents() : [];
    for (const ev of events.length ? events : [e]) {
      const p = this.local(ev);
      if (Math.hypot(p.px - g.start.px, p.py - g.start.py) > TAP_PX) g.moved = true;
      if (g.stroke) g.stroke.points.push([clamp(p.u), clamp(p.v)]);
      if (g.marker && g.moved) {
        clearTimeout(g.timer);
        const [x, y] = this.metres(p);
        g.drag = { id: g.marker.id, x, y };
      }
      if (this.app.mode === 'eyesup') this.feel(g, p);
    }
    if (g.stroke) this.app.redrawInk(this.activeStrokes());
    if (g.drag) this.app.redrawLive(g.drag);
  }

  up(e, cancelled) {
    const g = this.active.get(e.pointerId);
    if (!g) return;
    this.active.delete(e.pointerId);
    clearTimeout(g.timer);
    const p = this.local(e);
    const tap = !g.moved && performance.now() - g.t0 < TAP_MS;
    const mode = this.app.mode;
    if (mode === 'markers' && !cancelled && !g.longPressed) {
      if (g.drag) this.app.moveMarker(g.marker, g.drag.x, g.drag.y);
      else if (tap && !g.marker) this.app.placeMarker(this.app.kind, ...this.metres(p));
    } else if (mode === 'obstacles') {
      if (tap && !cancelled && !g.longPressed) this.app.obstacleTap(...this.metres(p), p, this.isDoubleTap(p));
    } else if (mode === 'eyesup') {
      if (g.stroke && !tap && !cancelled) this.regionStrokes.push(g.stroke);
      if (tap && !cancelled) this.eyesUpTap(p);
    } else if (g.stroke && !cancelled) {
      this.app.drawing.add(g.stroke);
    }
    this.app.redrawInk(this.activeStrokes());
    this.app.redrawLive(null);
  }

  longPress(pointerId) {
    const g = this.active.get(pointerId);
    if (!g || g.moved || !(g.marker || g.obstacle)) return;
    g.longPressed = true;
    vibrate(60);
    if (g.marker) this.app.removeMarker(g.marker);
    else this.app.removeObstacle(g.obstacle);
  }

  // Whether this tap completes a double tap (and, if so, starts the next pair afresh).
  isDoubleTap(p) {
    const now = performance.now();
    const last = this.lastTap;
    const double = !!last && now - last.t < DOUBLE_TAP_MS && Math.hypot(p.px - last.px, p.py - last.py) < DOUBLE_TAP_PX;
    this.lastTap = double ? null : { t: now, px: p.px, py: p.py };
    return double;
  }

  eyesUpTap(p) {
    if (!this.isDoubleTap(p)) return;
    if (!this.shading) {
      this.shading = true;
      this.regionStrokes = [];
      tone(880);
      vibrate(40);
      this.app.eyesUpState('Shading: double-tap again to deploy');
    } else {
      this.shading = false;
      tone(440, 200);
      vibrate([40, 60, 40]);
      const strokes = this.regionStrokes;
      this.regionStrokes = [];
      this.app.eyesUpState('Double-tap to start a region');
      this.app.eyesUpDone(strokes);
    }
  }

  resetEyesUp() {
    this.shading = false;
    this.regionStrokes = [];
    this.lastTap = null;
  }

  // Vibrate once each time the finger enters an obstacle or the operator's own place.
  feel(g, p) {
    const feature = featureAt(this.metres(p), this.app.field, this.app.operatorXY());
    if (feature && feature !== g.feature) vibrate(feature === 'operator' ? [20, 40, 20] : 35);
    g.feature = feature;
  }
}

function clamp(v) { return Math.min(1, Math.max(0, v)); }

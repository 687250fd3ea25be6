// Pointer input on the map: strokes (any number of fingers at once), markers (tap to
// place, drag to move, long-press to delete), buildings (tap the corners, tap the first
// one or double-tap to finish, long-press one to delete), the eyes-up double-tap regions,
// and moving the map itself.
//
// Moving the map: two fingers pan and pinch-zoom in every mode; a mouse pans with the right
// or middle button, and the wheel zooms (Leaflet's). Where one finger has nothing else to do
// (Markers or Obstacle mode, off any marker or building) it pans too.
//
// Two fingers that land together are either a map gesture or two strokes, told apart by
// how they move: their spacing changing is a pinch; moving together, they are two strokes
// when far apart (two hands) and a pan when close (one hand). Until that is clear their
// strokes are shown but not kept.

import { featureAt, tone, vibrate } from './feedback.js';
import { markerAt } from './markers.js';

const TAP_MS = 300;
const TAP_PX = 12;
const DOUBLE_TAP_MS = 450;
const DOUBLE_TAP_PX = 48;
const LONG_PRESS_MS = 650;
const CHORD_MS = 300; // a second finger this soon after the first may make a map gesture
const PINCH_PX = 30; // this change of two fingers' spacing is a pinch
const MOVED_PX = 20; // two fingers that each moved this far together ...
const APART_PX = 200; // ... and are this far apart draw two strokes, else pan

export class StageInput {
  // app: {mode, kind, brushWidth(), field, view(), map, drawing, markers(), operatorXY(),
  //       placeMarker(kind, x, y), moveMarker(m, x, y), removeMarker(m), eyesUpDone(strokes),
  //       redrawInk(active), redrawLive(), eyesUpState(text), obstacleAt(x, y),
  //       obstacleTap(x, y, p, double), removeObstacle(o), touched()}
  constructor(el, app) {
    this.el = el;
    this.app = app;
    this.active = new Map(); // pointerId -> gesture
    this.pair = null; // two young fingers not yet told apart: {a, b, d0}
    this.mapMove = null; // {points: Map(pointerId -> [x, y]), anchor, d0, mid0}
    this.lastTap = null;
    this.shading = false;
    this.regionStrokes = [];
    el.addEventListener('pointerdown', (e) => this.down(e));
    el.addEventListener('pointermove', (e) => this.move(e));
    el.addEventListener('pointerup', (e) => this.up(e, false));
    el.addEventListener('pointercancel', (e) => this.up(e, true));
    el.addEventListener('contextmenu', (e) => e.preventDefault());
  }

  // Where a pointer is: canvas pixels, normalized field (u, v) and the view they came from.
  local(e) {
    const r = this.el.getBoundingClientRect();
    const px = e.clientX - r.left;
    const py = e.clientY - r.top;
    const view = this.app.view();
    const [u, v] = view.pxToUV(px, py);
    return { px, py, u, v, view };
  }

  metres(p) {
    const [x, y] = p.view.fromPx(p.px, p.py);
    return [clamp(x, this.app.field.L1), clamp(y, this.app.field.L2)];
  }

  // Strokes on screen that are not in the drawing yet: fingers still down, and the
  // eyes-up region being shaded.
  activeStrokes() {
    return this.regionStrokes.concat([...this.active.values()].filter((g) => g.stroke).map((g) => g.stroke));
  }

  down(e) {
    if (e.target.closest && e.target.closest('.leaflet-control, .on-map')) return;
    if (e.pointerType === 'mouse' && e.button > 0) {
      if (e.button === 1 || e.button === 2) this.startMapMove(e, true);
      return;
    }
    e.preventDefault();
    this.el.setPointerCapture(e.pointerId);
    this.app.touched();
    if (this.mapMove) {
      this.mapMove.points.set(e.pointerId, [e.clientX, e.clientY]);
      this.reanchor();
      return;
    }
    const p = this.local(e);
    const mode = this.app.mode;
    const g = { id: e.pointerId, touch: e.pointerType === 'touch', start: p, last: p, t0: performance.now(),
                moved: false, feature: null };
    if (mode === 'markers') {
      g.marker = markerAt(this.app.markers(), p.view, p.px, p.py);
      if (g.marker) g.timer = setTimeout(() => this.longPress(e.pointerId), LONG_PRESS_MS);
      else g.canPan = true;
    } else if (mode === 'obstacles') {
      g.obstacle = this.app.obstacleAt(...this.metres(p));
      if (g.obstacle) g.timer = setTimeout(() => this.longPress(e.pointerId), LONG_PRESS_MS);
      else g.canPan = true;
    } else if (mode !== 'eyesup' || this.shading) {
      const strokeMode = mode === 'eyesup' ? 'attract' : mode;
      g.stroke = { mode: strokeMode, width: this.app.brushWidth(), points: [[clamp(p.u), clamp(p.v)]] };
    }
    if (g.touch) {
      const others = [...this.active.values()].filter((o) => o.touch);
      if (others.length === 1 && !this.pair && g.t0 - others[0].t0 < CHORD_MS && !others[0].panning) {
        const a = others[0];
        this.pair = { a, b: g, d0: Math.hypot(a.last.px - p.px, a.last.py - p.py), fresh: new Set() };
      }
    }
    this.active.set(e.pointerId, g);
    if (mode === 'eyesup') this.feel(g, p);
    this.app.redrawInk(this.activeStrokes());
  }

  move(e) {
    if (this.mapMove && this.mapMove.points.has(e.pointerId)) {
      e.preventDefault();
      this.mapMove.points.set(e.pointerId, [e.clientX, e.clientY]);
      this.moveMap();
      return;
    }
    const g = this.active.get(e.pointerId);
    if (!g) return;
    e.preventDefault();
    const events = typeof e.getCoalescedEvents === 'function' ? e.getCoalescedEvents() : [];
    for (const ev of events.length ? events : [e]) {
      const p = this.local(ev);
      if (Math.hypot(p.px - g.start.px, p.py - g.start.py) > TAP_PX) g.moved = true;
      if (g.canPan && g.moved && !this.pair) {
        g.panning = true;
        this.app.map.panBy(p.px - g.last.px, p.py - g.last.py);
        g.last = this.local(ev); // the map moved under the finger
        continue;
      }
      g.last = p;
      if (g.stroke) g.stroke.points.push([clamp(p.u), clamp(p.v)]);
      if (g.marker && g.moved) {
        clearTimeout(g.timer);
        const [x, y] = this.metres(p);
        g.drag = { id: g.marker.id, x, y };
      }
      if (this.app.mode === 'eyesup') this.feel(g, p);
    }
    if (this.pair && (this.pair.a === g || this.pair.b === g)) this.tellPairApart(g);
    if (g.stroke) this.app.redrawInk(this.activeStrokes());
    if (g.drag) this.app.redrawLive(g.drag);
  }

  up(e, cancelled) {
    if (this.mapMove && this.mapMove.points.has(e.pointerId)) {
      this.mapMove.points.delete(e.pointerId);
      if (this.mapMove.points.size) this.reanchor();
      else this.mapMove = null;
      return;
    }
    const g = this.active.get(e.pointerId);
    if (!g) return;
    this.active.delete(e.pointerId);
    clearTimeout(g.timer);
    if (this.pair && (this.pair.a === g || this.pair.b === g)) {
      // Lifted before the two told what they were: a two-finger tap, which does nothing.
      const other = this.pair.a === g ? this.pair.b : this.pair.a;
      this.pair = null;
      other.stroke = null;
      other.void = true;
      this.app.redrawInk(this.activeStrokes());
      return;
    }
    if (g.void) {
      this.app.redrawInk(this.activeStrokes());
      return;
    }
    const p = this.local(e);
    const tap = !g.moved && performance.now() - g.t0 < TAP_MS;
    const mode = this.app.mode;
    if (g.panning) {
      // the map moved; nothing else happens
    } else if (mode === 'markers' && !cancelled && !g.longPressed) {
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

  // Two young fingers: a pinch or a close pair moving together moves the map, a far pair
  // moving together draws two strokes; otherwise wait for more movement. Fingers report
  // one at a time, so the pair is judged once both have reported (or one has gone far
  // while the other stays put: a pinch about a resting thumb).
  tellPairApart(g) {
    const { a, b, d0, fresh } = this.pair;
    fresh.add(g.id);
    const d = Math.hypot(a.last.px - b.last.px, a.last.py - b.last.py);
    const ma = Math.hypot(a.last.px - a.start.px, a.last.py - a.start.py);
    const mb = Math.hypot(b.last.px - b.start.px, b.last.py - b.start.py);
    const pivot = Math.min(ma, mb) < 4 && Math.max(ma, mb) > 2 * PINCH_PX;
    if (fresh.size < 2 && !pivot) return;
    fresh.clear();
    if (pivot || Math.abs(d - d0) > PINCH_PX || (ma > MOVED_PX && mb > MOVED_PX && d0 < APART_PX)) {
      // The map follows the fingers from where they landed: what they did before the
      // pair was told apart counts too.
      this.pair = null;
      const r = this.el.getBoundingClientRect();
      this.mapMove = { points: new Map() };
      for (const f of [a, b]) {
        clearTimeout(f.timer);
        this.active.delete(f.id);
        this.mapMove.points.set(f.id, [f.start.px + r.left, f.start.py + r.top]);
      }
      this.reanchor();
      for (const f of [a, b]) this.mapMove.points.set(f.id, [f.last.px + r.left, f.last.py + r.top]);
      this.moveMap();
      this.app.redrawInk(this.activeStrokes());
      this.app.redrawLive(null);
    } else if (ma > MOVED_PX && mb > MOVED_PX) {
      this.pair = null; // two hands drawing
    }
  }

  // Fingers on the map changed: the gesture goes on from where they are now.
  startMapMove(e, mouse) {
    e.preventDefault();
    this.el.setPointerCapture(e.pointerId);
    this.mapMove = { points: new Map([[e.pointerId, [e.clientX, e.clientY]]]), mouse };
    this.reanchor();
  }

  reanchor() {
    const mm = this.mapMove;
    const pts = [...mm.points.values()].slice(0, 2);
    const r = this.el.getBoundingClientRect();
    mm.mid0 = midpoint(pts, r);
    mm.d0 = pts.length > 1 ? Math.hypot(pts[0][0] - pts[1][0], pts[0][1] - pts[1][1]) : 0;
    mm.anchor = this.app.map.anchor(mm.mid0);
  }

  moveMap() {
    const mm = this.mapMove;
    const pts = [...mm.points.values()].slice(0, 2);
    const r = this.el.getBoundingClientRect();
    const mid = midpoint(pts, r);
    const d = pts.length > 1 ? Math.hypot(pts[0][0] - pts[1][0], pts[0][1] - pts[1][1]) : 0;
    const scale = mm.d0 > 0 && d > 0 ? d / mm.d0 : 1;
    this.app.map.pinch(mm.anchor, mid, scale);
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

function clamp(v, max = 1) { return Math.min(max, Math.max(0, v)); }

function midpoint(pts, rect) {
  const n = pts.length;
  return [pts.reduce((s, p) => s + p[0], 0) / n - rect.left, pts.reduce((s, p) => s + p[1], 0) / n - rect.top];
}

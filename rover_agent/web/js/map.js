// The map itself: Leaflet (vendor/leaflet, loaded as a plain script) in Web Mercator, the
// field's rectangle placed by its GPS corners, the rover's own map under it (an image
// spanning the corners, or tiles from its offline archive), and the app's canvases as
// layers above. Everything the app draws goes through the View this gives (view.js).
//
// Leaflet's own drag, pinch and double-click handlers are off: one finger draws, so the
// app's input decides when fingers pan or zoom (input.js) and moves the map through here.
// The mouse wheel, the keyboard and the zoom buttons are Leaflet's.

import { getJSON } from './api.js';
import { View } from './view.js';

const L = window.L;
const ZOOM_IN_MAX = 6; // at most 2^6 times the fitted scale
const ZOOM_OUT_MAX = 1.5;
const FIT_PAD = 10;

// One canvas over the whole map, redrawn whenever the view changes; draw(ctx, view, w, h).
const CanvasLayer = L.Layer.extend({
  initialize(id, zIndex, draw) {
    this.id = id;
    this.zIndex = zIndex;
    this.draw = draw;
  },

  onAdd(map) {
    const c = (this.canvas = L.DomUtil.create('canvas', 'field-layer', map.getContainer()));
    c.id = this.id;
    c.style.zIndex = this.zIndex;
    this.resize();
  },

  onRemove() { L.DomUtil.remove(this.canvas); },

  resize() {
    const { x: w, y: h } = this._map.getSize();
    const dpr = window.devicePixelRatio || 1;
    const c = this.canvas;
    c.style.width = `${w}px`;
    c.style.height = `${h}px`;
    c.width = Math.round(w * dpr);
    c.height = Math.round(h * dpr);
    this.ctx = c.getContext('2d');
    this.ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    this.w = w;
    this.h = h;
  },
});

export class FieldMap {
  // el: the map's element; field: Field (corners known or assumed); onview(view): after
  // every change of the view (pan, zoom, resize).
  constructor(el, field, onview) {
    this.el = el;
    this.field = field;
    this.onview = onview;
    this.layers = [];
    this.imageLayer = null;
    this.tileLayer = null;
    this.fitted = true; // the operator has not moved the map since it was last fitted
    this.insets = { top: 0, bottom: 0, left: 0, right: 0 };
    const c = field.corners;
    this.bounds = L.latLngBounds([c.sw_lat, c.sw_lon], [c.ne_lat, c.ne_lon]);
    this.map = L.map(el, {
      zoomSnap: 0, zoomDelta: 0.5, wheelPxPerZoomLevel: 90,
      dragging: false, touchZoom: false, doubleClickZoom: false, boxZoom: false,
      zoomAnimation: false, fadeAnimation: false, markerZoomAnimation: false,
      zoomControl: false, attributionControl: true, inertia: false,
    });
    this.map.attributionControl.setPrefix(false);
    L.control.scale({ imperial: false, position: 'bottomleft', maxWidth: 140 }).addTo(this.map);
    this.map.on('move zoom viewreset', () => this.changed());
    this.map.on('resize', () => {
      for (const l of this.layers) l.resize();
      if (this.fitted) this.fit();
      else this.changed();
    });
    // The wheel and the keys zoom through Leaflet itself: the map is no longer as fitted.
    for (const ev of ['wheel', 'keydown']) el.addEventListener(ev, () => { this.fitted = false; }, { passive: true });
    this.fit();
  }

  // The rover's own map, if it serves one (GET /api/map); the plain grid otherwise.
  async loadBaseMap() {
    let doc = null;
    try {
      doc = await getJSON('/api/map');
    } catch {
      return null;
    }
    if (doc.tiles) {
      const t = doc.tiles;
      const opts = { minZoom: 0, maxZoom: 30, minNativeZoom: t.minzoom, maxNativeZoom: t.maxzoom,
                     attribution: t.attribution || '', keepBuffer: 1 };
      if (t.bounds) opts.bounds = L.latLngBounds([t.bounds[1], t.bounds[0]], [t.bounds[3], t.bounds[2]]);
      this.tileLayer = L.tileLayer(t.url, opts).addTo(this.map);
    }
    if (doc.image) {
      this.imageLayer = L.imageOverlay(doc.image.url, this.bounds, { interactive: false }).addTo(this.map);
    }
    this.field.map = doc;
    this.fit();
    return doc;
  }

  // The loaded map image, for an exported picture (null without one).
  imageElement() {
    const img = this.imageLayer && this.imageLayer.getElement();
    return img && img.complete && img.naturalWidth ? img : null;
  }

  get hasBaseMap() { return Boolean(this.imageLayer || this.tileLayer); }

  addCanvas(id, zIndex, draw) {
    const layer = new CanvasLayer(id, zIndex, draw).addTo(this.map);
    this.layers.push(layer);
    return layer;
  }

  // The field's rectangle in the map element's pixels, now.
  view() {
    const nw = this.map.latLngToContainerPoint(this.bounds.getNorthWest());
    const se = this.map.latLngToContainerPoint(this.bounds.getSouthEast());
    return new View(this.field, nw.x, nw.y, se.x - nw.x, se.y - nw.y);
  }

  // How many times the fitted scale the map shows (1 when fitted).
  get zoomFactor() { return 2 ** (this.map.getZoom() - this.fitZoom); }

  // Parts of the map element covered by bars over it (phones): kept clear when fitting.
  setInsets(insets) {
    const changed = JSON.stringify(insets) !== JSON.stringify(this.insets);
    this.insets = insets;
    if (changed) {
      this.map.invalidateSize({ pan: false });
      if (this.fitted) this.fit();
    }
  }

  fit() {
    const i = this.insets;
    const opts = { paddingTopLeft: [i.left + FIT_PAD, i.top + FIT_PAD],
                   paddingBottomRight: [i.right + FIT_PAD, i.bottom + FIT_PAD], animate: false };
    this.map.setMinZoom(0);
    this.map.setMaxZoom(30);
    this.fitZoom = this.map.getBoundsZoom(this.bounds, false, L.point(opts.paddingTopLeft).add(opts.paddingBottomRight));
    this.map.setMinZoom(this.fitZoom - ZOOM_OUT_MAX);
    this.map.setMaxZoom(this.fitZoom + ZOOM_IN_MAX);
    this.map.fitBounds(this.bounds, opts);
    this.fitted = true;
    this.changed();
  }

  zoomBy(delta) {
    this.fitted = false;
    this.map.setZoom(this.map.getZoom() + delta, { animate: false });
  }

  panBy(dx, dy) {
    this.fitted = false;
    this.map.panBy([-dx, -dy], { animate: false });
    this.keepFieldInSight();
  }

  // Pinch: the point of the field under `from` (map pixels, at the gesture's start zoom z0)
  // goes under `to`, at zoom z0 + log2(scale).
  pinch(anchor, to, scale) {
    this.fitted = false;
    const m = this.map;
    const z = Math.min(m.getMaxZoom(), Math.max(m.getMinZoom(), anchor.zoom + Math.log2(scale)));
    const half = m.getSize().divideBy(2);
    const centre = m.project(anchor.latlng, z).subtract(L.point(to).subtract(half));
    m.setView(m.unproject(centre, z), z, { animate: false });
    this.keepFieldInSight();
  }

  anchor(p) {
    return { latlng: this.map.containerPointToLatLng(L.point(p)), zoom: this.map.getZoom() };
  }

  // A quarter of the map at least stays field, so a pan never loses it.
  keepFieldInSight() {
    const v = this.view();
    const { x: w, y: h } = this.map.getSize();
    const dx = Math.max(0, w * 0.25 - (v.x + v.w)) - Math.max(0, v.x - w * 0.75);
    const dy = Math.max(0, h * 0.25 - (v.y + v.h)) - Math.max(0, v.y - h * 0.75);
    if (dx || dy) this.map.panBy([-dx, -dy], { animate: false });
  }

  changed() {
    if (this.fitZoom !== undefined) this.onview(this.view());
  }
}

// The screen around the map: what lies over it (phones), and the sheets opened over it.

const $ = (sel) => document.querySelector(sel);

// How far bars over the map reach into it from each side. On a phone the bars lie over the
// map and the field is fitted into what they leave free; elsewhere they sit beside it and
// only the zoom buttons, beside the map's middle, are kept clear of.
export function mapInsets() {
  const stage = $('#stage').getBoundingClientRect();
  const insets = { top: 0, bottom: 0, left: 0, right: 0 };
  for (const el of document.querySelectorAll('.over-map')) {
    if (el.hidden || !['absolute', 'fixed'].includes(getComputedStyle(el).position)) continue;
    const r = el.getBoundingClientRect();
    if (!r.height || r.bottom <= stage.top || r.top >= stage.bottom) continue;
    if (r.top - stage.top < stage.bottom - r.bottom) insets.top = Math.max(insets.top, r.bottom - stage.top);
    else insets.bottom = Math.max(insets.bottom, stage.bottom - r.top);
  }
  const mb = $('.map-buttons').getBoundingClientRect();
  const middle = stage.top + stage.height / 2;
  if (mb.top < middle && mb.bottom > middle) insets.right = stage.right - mb.left;
  const root = document.documentElement.style;
  root.setProperty('--inset-top', `${Math.round(insets.top)}px`);
  root.setProperty('--inset-bottom', `${Math.round(insets.bottom)}px`);
  return insets;
}

// Phones: the tools and the panels are sheets over the map, one open at a time (or none).
export function openSheet(name, onpanels = () => {}) {
  if ((document.body.dataset.sheet || '') === (name || '')) return;
  document.body.dataset.sheet = name || '';
  $('#tools-toggle').setAttribute('aria-expanded', String(name === 'tools'));
  $('#panel-toggle').setAttribute('aria-expanded', String(name === 'panels'));
  if (name === 'panels') onpanels();
}

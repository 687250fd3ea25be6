// The whole field as a picture to keep: the map image (tiles are not drawn in), buildings,
// target, drawing, markers and rovers, with a scale bar and a north arrow.

import { drawBase, drawChrome } from './field.js';
import { drawMarkers } from './markers.js';
import { drawGrid } from './overlay.js';
import { drawSwarm } from './swarm.js';
import { View } from './view.js';

export function fieldPicture({ field, image, target, drawing, markers, swarm, team }, w = 1200) {
  const h = Math.round(w / field.aspect);
  const whole = View.whole(field, w, h);
  const c = document.createElement('canvas');
  c.width = w;
  c.height = h;
  const ctx = c.getContext('2d');
  drawBase(ctx, whole, { plain: true, image });
  if (target) drawGrid(ctx, target, whole);
  const ink = document.createElement('canvas');
  ink.width = w;
  ink.height = h;
  drawing.render(ink.getContext('2d'), whole, w, h);
  ctx.globalAlpha = 0.55;
  ctx.drawImage(ink, 0, 0);
  ctx.globalAlpha = 1;
  drawMarkers(ctx, markers, whole);
  drawSwarm(ctx, swarm, whole, team);
  drawChrome(ctx, whole);
  return c;
}

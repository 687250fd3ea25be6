// Grids drawn over the map: the active target and the team's coverage reconstruction.

// A (height x width, row 0 north) grid -> an ImageBitmap-ready canvas, one pixel a cell.
export function gridCanvas(grid, rgb) {
  const { width, height, data } = grid;
  const c = document.createElement('canvas');
  c.width = width;
  c.height = height;
  if (!data) return c;
  let max = 0;
  for (const v of data) if (v > max) max = v;
  const img = c.getContext('2d').createImageData(width, height);
  for (let i = 0; i < data.length; i++) {
    const a = max > 0 ? Math.max(0, data[i]) / max : 0;
    img.data[i * 4] = rgb[0];
    img.data[i * 4 + 1] = rgb[1];
    img.data[i * 4 + 2] = rgb[2];
    img.data[i * 4 + 3] = Math.round(150 * a);
  }
  c.getContext('2d').putImageData(img, 0, 0);
  return c;
}

// The grid stretched over the field's rectangle, wherever the view puts it.
export function drawGrid(ctx, gridCanvasEl, view, smooth = true) {
  ctx.save();
  ctx.imageSmoothingEnabled = smooth;
  ctx.drawImage(gridCanvasEl, view.x, view.y, view.w, view.h);
  ctx.restore();
}

export const TARGET_RGB = [200, 30, 120];
export const COVERAGE_RGB = [240, 140, 0];

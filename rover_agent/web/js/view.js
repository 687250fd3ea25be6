// Where the field is on a canvas: the one conversion between field metres, normalized field
// coordinates and pixels that everything drawn or touched on the map goes through.
//
// Field metres: x east and y north of the field's SW corner. Normalized (u, v): u in [0, 1]
// from the WEST edge, v in [0, 1] from the NORTH edge, as the rows and columns of a grid.
// Pixels: CSS pixels of the canvas, the field's rectangle at (x, y) with size w x h. North is
// up on every map the app draws, so the rectangle is never rotated.

export class View {
  constructor(field, x, y, w, h) {
    this.field = field;
    this.x = x;
    this.y = y;
    this.w = w;
    this.h = h;
  }

  // The whole field filling a w x h canvas (an exported picture).
  static whole(field, w, h) { return new View(field, 0, 0, w, h); }

  get pxPerMetre() { return this.w / this.field.L1; }

  uvToPx(u, v) { return [this.x + u * this.w, this.y + v * this.h]; }
  pxToUV(px, py) { return [(px - this.x) / this.w, (py - this.y) / this.h]; }

  toPx(x, y) { return this.uvToPx(x / this.field.L1, 1 - y / this.field.L2); }
  fromPx(px, py) {
    const [u, v] = this.pxToUV(px, py);
    return [u * this.field.L1, (1 - v) * this.field.L2];
  }

  // Whether a rectangle of the canvas (cw x ch) shows any of the field.
  visibleIn(cw, ch) { return this.x < cw && this.y < ch && this.x + this.w > 0 && this.y + this.h > 0; }
}

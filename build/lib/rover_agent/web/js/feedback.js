// Cues for eyes-up use: short tones (WebAudio), vibration where the device has it, and
// where the finger is relative to obstacles and the operator's own position.

let audio = null;

export function tone(freq, ms = 120) {
  try {
    audio = audio || new (window.AudioContext || window.webkitAudioContext)();
    const osc = audio.createOscillator();
    const gain = audio.createGain();
    osc.frequency.value = freq;
    gain.gain.setValueAtTime(0.25, audio.currentTime);
    gain.gain.exponentialRampToValueAtTime(0.001, audio.currentTime + ms / 1000);
    osc.connect(gain).connect(audio.destination);
    osc.start();
    osc.stop(audio.currentTime + ms / 1000);
  } catch { /* no audio on this device */ }
}

export function vibrate(pattern) {
  if (typeof navigator.vibrate === 'function') navigator.vibrate(pattern);
}

export function insidePolygon([x, y], poly) {
  let inside = false;
  for (let i = 0, j = poly.length - 1; i < poly.length; j = i++) {
    const [xi, yi] = poly[i];
    const [xj, yj] = poly[j];
    if ((yi > y) !== (yj > y) && x < ((xj - xi) * (y - yi)) / (yj - yi) + xi) inside = !inside;
  }
  return inside;
}

const OPERATOR_RADIUS_M = 4;

// What lies under a point in field metres: 'obstacle', 'operator' or null.
export function featureAt(xy, field, operatorXY) {
  if (operatorXY && Math.hypot(xy[0] - operatorXY[0], xy[1] - operatorXY[1]) < OPERATOR_RADIUS_M) return 'operator';
  for (const poly of field.obstacles) if (poly && poly.length >= 3 && insidePolygon(xy, poly)) return 'obstacle';
  return null;
}

// The operator's own place from browser geolocation, in field metres (null until known).
export class OperatorPosition {
  constructor(field) {
    this.field = field;
    this.xy = null;
    this.watch = null;
  }

  start() {
    if (this.watch !== null || !this.field.corners || !navigator.geolocation) return;
    this.watch = navigator.geolocation.watchPosition(
      (p) => { this.xy = this.field.geoToXY(p.coords.latitude, p.coords.longitude); },
      () => { this.xy = null; },
      { enableHighAccuracy: true, maximumAge: 2000 },
    );
  }

  stop() {
    if (this.watch !== null) navigator.geolocation.clearWatch(this.watch);
    this.watch = null;
  }
}

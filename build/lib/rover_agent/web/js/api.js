// REST reads and the operator token (kept in localStorage).

const TOKEN_KEY = 'rover-agent.token';

export const token = {
  get: () => localStorage.getItem(TOKEN_KEY) || '',
  set: (t) => (t ? localStorage.setItem(TOKEN_KEY, t) : localStorage.removeItem(TOKEN_KEY)),
};

export async function getJSON(path) {
  const r = await fetch(path, { cache: 'no-store' });
  if (!r.ok) throw new Error(`${path}: HTTP ${r.status}`);
  return r.json();
}

// A state change over REST (used when the websocket is not open); resolves to the ack
// document or rejects with the API's one-line reason.
export async function send(method, path, body) {
  const headers = { 'Content-Type': 'application/json' };
  const t = token.get();
  if (t) headers.Authorization = `Bearer ${t}`;
  const r = await fetch(path, { method, headers, body: body === undefined ? undefined : JSON.stringify(body) });
  let doc = {};
  try { doc = await r.json(); } catch { /* empty or non-JSON body */ }
  if (!r.ok) {
    const err = new Error(doc.detail || `HTTP ${r.status}`);
    err.status = r.status;
    throw err;
  }
  return doc;
}

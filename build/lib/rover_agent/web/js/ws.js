// The operator websocket: authenticates with a first `auth` message, reconnects by itself,
// and turns each request into a promise settled by its `ack` or `error` reply.

const REPLY_TIMEOUT_MS = 10000;

export class Link {
  constructor(url, getToken) {
    this.url = url;
    this.getToken = getToken;
    this.ws = null;
    this.state = 'connecting';
    this.pending = new Map();
    this.nextId = 1;
    this.backoff = 500;
    this.onstate = () => {};
    this.onmessage = () => {};
    this.timer = null;
  }

  get open() { return this.state === 'open'; }

  setState(state, detail = '') {
    this.state = state;
    this.onstate(state, detail);
  }

  connect() {
    clearTimeout(this.timer);
    if (this.ws) {
      this.ws.onclose = null;
      this.ws.close();
    }
    this.setState('connecting');
    const ws = (this.ws = new WebSocket(this.url));
    let refusal = '';
    ws.onopen = () => ws.send(JSON.stringify({ type: 'auth', id: 'auth', token: this.getToken() }));
    ws.onmessage = (ev) => {
      let msg;
      try { msg = JSON.parse(ev.data); } catch { return; }
      if (msg.type === 'hello') {
        this.backoff = 500;
        this.setState('open');
      } else if (msg.type === 'error' && String(msg.reason || '').startsWith('unauthorized')) {
        refusal = msg.reason;
      }
      if ((msg.type === 'ack' || msg.type === 'error') && this.pending.has(msg.id)) {
        const { resolve, reject, timer } = this.pending.get(msg.id);
        clearTimeout(timer);
        this.pending.delete(msg.id);
        if (msg.type === 'ack') resolve(msg);
        else reject(Object.assign(new Error(msg.reason || 'refused'), { status: msg.status }));
        return;
      }
      this.onmessage(msg);
    };
    ws.onclose = (ev) => {
      this.failPending('connection closed');
      if (ev.code === 1008 || refusal) {
        // A wrong or missing token will not fix itself: wait for a new one, poll slowly.
        this.setState('unauthorized', refusal || ev.reason);
        this.timer = setTimeout(() => this.connect(), 15000);
        return;
      }
      this.setState('closed');
      this.timer = setTimeout(() => this.connect(), this.backoff);
      this.backoff = Math.min(this.backoff * 2, 5000);
    };
  }

  failPending(reason) {
    for (const { reject, timer } of this.pending.values()) {
      clearTimeout(timer);
      reject(new Error(reason));
    }
    this.pending.clear();
  }

  request(type, body = {}) {
    if (!this.open) return Promise.reject(new Error('not connected'));
    const id = `m${this.nextId++}`;
    return new Promise((resolve, reject) => {
      const timer = setTimeout(() => {
        this.pending.delete(id);
        reject(new Error(`no answer to ${type} within ${REPLY_TIMEOUT_MS / 1000} s`));
      }, REPLY_TIMEOUT_MS);
      this.pending.set(id, { resolve, reject, timer });
      this.ws.send(JSON.stringify({ type, id, ...body }));
    });
  }
}

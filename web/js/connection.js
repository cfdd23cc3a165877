// The WebSocket to `tactar serve`: hello on open, reconnect with backoff, latency and
// uplink-rate bookkeeping. Text and binary frames are decoded by protocol.js; listeners
// get only valid messages, and every dropped one goes to `onBad`.

import { Bad, decodeBinary, decodeText, helloMessage, pingMessage } from "./protocol.js";

export const BACKOFF_MIN_MS = 250;
export const BACKOFF_MAX_MS = 4000;
const PING_INTERVAL_MS = 1000;
const RATE_WINDOW_MS = 1000;

/** Exponential backoff with +-20 % jitter: attempt 0 -> ~250 ms, capped at 4 s. */
export function backoffMs(attempt, rand = Math.random) {
  const base = Math.min(BACKOFF_MAX_MS, BACKOFF_MIN_MS * 2 ** Math.min(attempt, 10));
  return Math.round(base * (0.8 + 0.4 * rand()));
}

export function wsUrl(loc, token) {
  const proto = loc.protocol === "https:" ? "wss:" : "ws:";
  const q = token ? `?token=${encodeURIComponent(token)}` : "";
  return `${proto}//${loc.host}/ws${q}`;
}

export class Connection {
  /**
   * @param {string} url WebSocket URL (wsUrl()).
   * @param {object} handlers onMessage(msg), onBinary(frame), onBad(bad), onStatus(status),
   *   onOpen(), onClose(info)
   */
  constructor(url, handlers, { wantControl = true, clientDetail = "" } = {}) {
    this.url = url;
    this.h = handlers;
    this.wantControl = wantControl;
    this.clientDetail = clientDetail;
    this.ws = null;
    this.status = "connecting"; // connecting | open | reconnecting | closed
    this.attempt = 0;
    this.connects = 0; // successful opens
    this.closedByUser = false;
    this.fatal = null; // set when the server refuses us for good (schema mismatch)
    this.rttMs = NaN;
    this.netMs = NaN;
    this.sent = 0; // uplink messages sent (all kinds)
    this.framesSent = 0; // xr_frame messages sent
    this.framesSkipped = 0; // xr_frame not sent because the socket was not open
    this.uplinkHz = 0;
    this.received = 0;
    this._rateCount = 0;
    this._rateT0 = performance.now();
    this._pingTimer = null;
    this._retryTimer = null;
  }

  open() {
    this.closedByUser = false;
    this._connect();
  }

  close() {
    this.closedByUser = true;
    clearTimeout(this._retryTimer);
    clearInterval(this._pingTimer);
    if (this.ws) this.ws.close(1000, "page closed");
    this._setStatus("closed");
  }

  get isOpen() {
    return this.ws !== null && this.ws.readyState === WebSocket.OPEN;
  }

  _setStatus(s) {
    if (this.status === s) return;
    this.status = s;
    if (this.h.onStatus) this.h.onStatus(s);
  }

  _connect() {
    let ws;
    try {
      ws = new WebSocket(this.url);
    } catch (err) {
      this._scheduleRetry();
      return;
    }
    ws.binaryType = "arraybuffer";
    this.ws = ws;
    ws.onopen = () => {
      this.attempt = 0;
      this.connects++;
      ws.send(helloMessage(this.wantControl, this.clientDetail));
      this.sent++;
      this._setStatus("open");
      clearInterval(this._pingTimer);
      this._pingTimer = setInterval(() => this.ping(), PING_INTERVAL_MS);
      if (this.h.onOpen) this.h.onOpen();
    };
    ws.onmessage = (ev) => this._onMessage(ev.data);
    ws.onclose = (ev) => {
      clearInterval(this._pingTimer);
      if (this.ws === ws) this.ws = null;
      if (this.h.onClose) this.h.onClose({ code: ev.code, reason: ev.reason });
      if (ev.code === 4001) {
        this.fatal = ev.reason || "schema mismatch: reload the page";
      }
      if (this.closedByUser || this.fatal) {
        this._setStatus("closed");
        return;
      }
      this._scheduleRetry();
    };
    ws.onerror = () => { /* onclose follows and schedules the retry */ };
  }

  _scheduleRetry() {
    this._setStatus("reconnecting");
    clearTimeout(this._retryTimer);
    const wait = backoffMs(this.attempt++);
    this._retryTimer = setTimeout(() => this._connect(), wait);
  }

  _onMessage(data) {
    this.received++;
    let msg;
    try {
      msg = typeof data === "string" ? decodeText(data) : decodeBinary(data);
    } catch (err) {
      msg = new Bad(`decoder failed: ${err && err.message}`);
    }
    if (msg instanceof Bad) {
      if (this.h.onBad) this.h.onBad(msg);
      return;
    }
    if (typeof data !== "string") {
      if (this.h.onBinary) this.h.onBinary(msg);
      return;
    }
    if (msg.type === "pong") {
      this.rttMs = performance.now() - msg.t_client_ms;
      this.netMs = this.rttMs;
    }
    if (this.h.onMessage) this.h.onMessage(msg);
  }

  /** Send a text frame if the socket is open; returns whether it went out. */
  send(text) {
    const ws = this.ws;
    if (ws === null || ws.readyState !== WebSocket.OPEN) return false;
    ws.send(text);
    this.sent++;
    return true;
  }

  /** The per-XR-frame uplink: counted for the uplink rate. */
  sendFrame(text, now) {
    if (this.send(text)) {
      this.framesSent++;
      this._rateCount++;
    } else {
      this.framesSkipped++;
    }
    this.tickRate(now);
  }

  tickRate(now) {
    const dt = now - this._rateT0;
    if (dt >= RATE_WINDOW_MS) {
      this.uplinkHz = (this._rateCount * 1000) / dt;
      this._rateCount = 0;
      this._rateT0 = now;
    }
  }

  ping() {
    this.send(pingMessage(performance.now()));
  }

  /**
   * Round trip measured from the controller's echo in `state`: the whole loop, and the
   * part outside the server (minus the time the uplink waited there for the state tick).
   */
  noteEcho(echo, now) {
    if (!echo) return;
    this.rttMs = now - echo.t_client_ms;
    this.netMs = this.rttMs - echo.held_ms;
  }
}

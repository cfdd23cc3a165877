// The HUD: connection state, round-trip latency, uplink rate, recording and episodes,
// clutch, mode and warnings. Drawn twice from one model: DOM on the desktop, and a
// head-locked canvas texture in XR (DOM overlays are not shown in an immersive session).
// Per frame, `update()` only compares a few numbers; text and texture are rebuilt at most
// `REDRAW_HZ` times a second and only when something changed.

import * as THREE from "three";

const REDRAW_HZ = 5;
const WARNING_TTL_MS = 5000;
const MAX_WARNINGS = 6;

export class Hud {
  constructor(doc, camera) {
    this.el = {
      conn: doc.getElementById("hud-conn"),
      rtt: doc.getElementById("hud-rtt"),
      uplink: doc.getElementById("hud-uplink"),
      rec: doc.getElementById("hud-rec"),
      clutch: doc.getElementById("hud-clutch"),
      mode: doc.getElementById("hud-mode"),
      warnings: doc.getElementById("hud-warnings"),
    };
    this.model = {
      conn: "connecting", role: "", rttMs: NaN, netMs: NaN, uplinkHz: 0, recording: "-", episode: 0,
      saved: 0, clutch: "-", mode: "teleop",
    };
    this.lines = ["", "", "", "", "", ""];
    /** Persistent conditions (safety hold, sensor lost, ...), key -> text. */
    this.conditions = new Map();
    /** Transient warnings (dropped messages, server errors): key -> {text, until, n}. */
    this.transient = new Map();
    this.warnCount = 0;
    this.dirty = true;
    this._lastDraw = -1e9;
    this._sig = "";

    // XR panel, 0.9 m in front, slightly down and left; drawn only while presenting
    this.canvas = doc.createElement("canvas");
    this.canvas.width = 512;
    this.canvas.height = 320;
    this.ctx = this.canvas.getContext("2d");
    this.texture = new THREE.CanvasTexture(this.canvas);
    this.texture.colorSpace = THREE.SRGBColorSpace;
    const mat = new THREE.MeshBasicMaterial({
      map: this.texture, transparent: true, depthTest: false, depthWrite: false,
    });
    this.panel = new THREE.Mesh(new THREE.PlaneGeometry(0.32, 0.2), mat);
    this.panel.position.set(-0.26, -0.2, -0.8);
    this.panel.rotation.set(0.15, 0.25, 0);
    this.panel.renderOrder = 10;
    this.panel.visible = false;
    camera.add(this.panel);
  }

  set(key, value) {
    if (this.model[key] !== value) {
      this.model[key] = value;
      this.dirty = true;
    }
  }

  /** A warning that stays while `on` (keyed; e.g. "hold:main", "stale:left/gel"). */
  condition(key, on, text = "") {
    const had = this.conditions.get(key);
    if (on) {
      if (had !== text) { this.conditions.set(key, text); this.dirty = true; }
    } else if (had !== undefined) {
      this.conditions.delete(key);
      this.dirty = true;
    }
  }

  /** A warning shown for a few seconds; repeats of the same key are counted. */
  warn(key, text, now = performance.now()) {
    this.warnCount++;
    const w = this.transient.get(key);
    if (w) { w.n++; w.text = text; w.until = now + WARNING_TTL_MS; }
    else this.transient.set(key, { text, until: now + WARNING_TTL_MS, n: 1 });
    this.dirty = true;
  }

  warnings(now = performance.now()) {
    const out = [];
    for (const text of this.conditions.values()) out.push({ text, error: true });
    for (const [key, w] of this.transient) {
      if (w.until < now) { this.transient.delete(key); this.dirty = true; continue; }
      out.push({ text: w.n > 1 ? `${w.text} (x${w.n})` : w.text, error: false });
    }
    return out.slice(0, MAX_WARNINGS);
  }

  /** Per frame; cheap unless a redraw is due. */
  update(now, presenting) {
    if (this.panel.visible !== presenting) { this.panel.visible = presenting; this.dirty = true; }
    if (!this.dirty || now - this._lastDraw < 1000 / REDRAW_HZ) return false;
    this._lastDraw = now;
    this.dirty = false;
    this._redraw(now, presenting);
    return true;
  }

  _format() {
    const m = this.model;
    let rtt = Number.isFinite(m.rttMs) ? `${m.rttMs.toFixed(0)} ms` : "-";
    if (Number.isFinite(m.netMs) && Number.isFinite(m.rttMs) && m.netMs < m.rttMs - 0.5) {
      rtt += ` (net ${m.netMs.toFixed(0)})`;
    }
    const rec = m.recording === "recording" ? `REC ep ${m.episode}` : `${m.recording} (next ep ${m.episode})`;
    return {
      conn: m.role ? `${m.conn} (${m.role})` : m.conn,
      rtt,
      uplink: `${m.uplinkHz.toFixed(0)} msg/s`,
      rec: `${rec}, saved ${m.saved}`,
      clutch: m.clutch,
      mode: m.mode,
    };
  }

  _redraw(now, presenting) {
    const f = this._format();
    const warns = this.warnings(now);
    const el = this.el;
    if (el.conn) {
      el.conn.textContent = f.conn;
      el.conn.dataset.state = this.model.conn;
      el.rtt.textContent = f.rtt;
      el.uplink.textContent = f.uplink;
      el.rec.textContent = f.rec;
      el.clutch.textContent = f.clutch;
      el.mode.textContent = f.mode;
      const ul = el.warnings;
      while (ul.firstChild) ul.removeChild(ul.firstChild);
      for (const w of warns) {
        const li = document.createElement("li");
        li.textContent = w.text;
        if (w.error) li.className = "error";
        ul.appendChild(li);
      }
    }
    if (presenting) this._drawCanvas(f, warns);
  }

  _drawCanvas(f, warns) {
    const c = this.ctx, W = this.canvas.width, H = this.canvas.height;
    c.clearRect(0, 0, W, H);
    c.fillStyle = "rgba(0, 0, 0, 0.6)";
    c.fillRect(0, 0, W, H);
    c.font = "26px monospace";
    const rows = [["link", f.conn], ["rtt", f.rtt], ["uplink", f.uplink], ["rec", f.rec],
      ["clutch", f.clutch], ["mode", f.mode]];
    let y = 34;
    for (const [k, v] of rows) {
      c.fillStyle = "#9aa3ad"; c.fillText(k, 14, y);
      c.fillStyle = k === "link" && this.model.conn !== "open" ? "#f2c94c" : "#f0f0f0";
      c.fillText(v, 120, y);
      y += 32;
    }
    c.font = "22px sans-serif";
    for (const w of warns) {
      if (y > H - 6) break;
      c.fillStyle = w.error ? "#ff6b6b" : "#ffb454";
      c.fillText(w.text.slice(0, 42), 14, y);
      y += 26;
    }
    this.texture.needsUpdate = true;
  }
}

// Synthetic server traffic for the benchmark (tactar/bench/web.py): a rig of arms with one
// optical sensor each plus the wrench stream, and a cycle of prebuilt `state` messages and
// arrow frames. `feed()` hands the next ones to the app exactly as the socket handlers do,
// so the measured per-frame work is the real apply path.

import { ARROW_FLOATS, SCHEMA } from "./protocol.js";

const CYCLE = 32;

function pose(x, y, z, yaw) {
  return { position: [x, y, z], quaternion_xyzw: [0, Math.sin(yaw / 2), 0, Math.cos(yaw / 2)] };
}

export class SyntheticFeed {
  /** arms: names; markers: per optical sensor (rows x cols grid on a 20 x 15 mm gel). */
  constructor({ arms = ["left", "right"], markers = 63, rows = 7, cols = 9 } = {}) {
    this.arms = arms.map((name) => ({ name, hand: name === "left" ? "left" : "right", mode: "full", gripper_max_width_m: 0.08 }));
    this.sensors = [];
    for (const a of arms) {
      this.sensors.push({ name: `${a}/gel`, arm: a, kind: "optical", rate_hz: 25, marker_count: markers });
      this.sensors.push({ name: `${a}/wrench`, arm: a, kind: "force", rate_hz: 60, marker_count: 0 });
    }
    this.states = [];
    this.frames = new Map();
    for (const s of this.sensors) this.frames.set(s.name, []);
    for (let k = 0; k < CYCLE; k++) {
      const ph = (2 * Math.PI * k) / CYCLE;
      const armsState = {};
      arms.forEach((a, i) => {
        armsState[a] = {
          T_xr_tcp: pose(-0.2 + 0.4 * i + 0.02 * Math.sin(ph), 1.0 + 0.01 * Math.cos(ph), -0.5, 0.2 * Math.sin(ph)),
          gripper_width_m: 0.04, gripper_force_n: 5, engaged: k % 16 < 8, holding: k % 16 >= 8, fault: "",
        };
      });
      this.states.push({
        type: "state", t_server_ns: k * 16666667, arms: armsState,
        recording: { state: k < CYCLE / 2 ? "recording" : "idle", episode: 3, elapsed_s: k / 60, saved: 2, recorder: "bench" },
        controller_id: 1, echo: null,
      });
      for (const s of this.sensors) {
        const n = s.kind === "force" ? 2 : s.marker_count;
        const rec = new Float32Array(n * ARROW_FLOATS);
        for (let i = 0; i < n; i++) {
          const r = Math.floor(i / cols), c = i % cols;
          const sx = s.kind === "force" ? 0 : (c - (cols - 1) / 2) * 0.0022;
          const sz = s.kind === "force" ? 0 : (r - (rows - 1) / 2) * 0.0022;
          const sy = s.kind === "force" ? 0 : -0.012;
          const m = 0.002 * (1 + Math.sin(ph + 0.3 * i));
          const o = i * ARROW_FLOATS;
          rec[o] = sx; rec[o + 1] = sy; rec[o + 2] = sz;
          rec[o + 3] = sx + m * Math.cos(ph); rec[o + 4] = sy + 0.3 * m; rec[o + 5] = sz + m * Math.sin(ph);
          rec[o + 6] = Math.min(1, m / 0.004);
          if (s.kind === "force") { rec[o + 3] = 0.05 * Math.cos(ph + i); rec[o + 4] = 0.02; rec[o + 5] = 0.03; }
        }
        this.frames.get(s.name).push({ kind: 1, name: s.name, count: n, arrows: rec, index: k });
      }
    }
    this.k = 0;
    this.twinFrames = null; // decoded kind-3 frames (api.benchTwin)
  }

  welcome() {
    return {
      type: "welcome", schema: SCHEMA, client_id: 1, role: "control", reason: "", arms: this.arms,
      sensors: this.sensors, cameras: [], buttons: {}, state_hz: 60,
      T_xr_world: { position: [0, 0.75, -0.6], quaternion_xyzw: [-0.5, 0.5, 0.5, 0.5] },
    };
  }

  /** Hand the next state and every sensor's next frame to the app. */
  feed(app) {
    const k = this.k++ % CYCLE;
    app.pendingState = this.states[k];
    for (let i = 0; i < this.sensors.length; i++) {
      const name = this.sensors[i].name;
      app.pendingArrows.set(name, this.frames.get(name)[k]);
    }
    if (this.twinFrames) app.pendingTwin = this.twinFrames[k % this.twinFrames.length];
  }
}

// Wire protocol, schema 3 (docs/protocol.md is the single source of truth).
//
// Decoding never throws: every decoder returns either a message or a `Bad` with a reason
// the HUD shows. Messages with an unknown schema, missing fields, wrong types or
// non-finite numbers are dropped whole.

export const SCHEMA = 3;
export const CLIENT_NAME = "tactar-web/0.1";

export const KIND_ARROWS = 1;
export const KIND_JPEG = 2;
export const KIND_TWIN = 3;
export const TWIN_FLOATS = 7;
export const HEADER_BYTES = 32;
export const ARROW_FLOATS = 7;
const MAGIC = [0x54, 0x41, 0x43, 0x54]; // "TACT"

/** A dropped message: why, and which type it claimed to be. */
export class Bad {
  constructor(reason, type = "?") {
    this.reason = reason;
    this.type = type;
  }
}

const isObj = (v) => v !== null && typeof v === "object" && !Array.isArray(v);
const isNum = (v) => typeof v === "number" && Number.isFinite(v);
const isInt = (v) => Number.isInteger(v);
const isStr = (v) => typeof v === "string";
const isBool = (v) => typeof v === "boolean";

function finiteArray(v, n) {
  if (!Array.isArray(v) || v.length !== n) return false;
  for (let i = 0; i < n; i++) if (!isNum(v[i])) return false;
  return true;
}

/** A wire pose {position: [3], quaternion_xyzw: [4]} with finite numbers, non-zero quat. */
export function isPose(p) {
  if (!isObj(p) || !finiteArray(p.position, 3) || !finiteArray(p.quaternion_xyzw, 4)) {
    return false;
  }
  const q = p.quaternion_xyzw;
  return q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3] > 1e-12;
}

function checkWelcome(m) {
  if (m.schema !== SCHEMA) {
    return `server speaks schema ${JSON.stringify(m.schema)}, this page speaks ${SCHEMA}: reload`;
  }
  if (!isInt(m.client_id)) return "client_id missing";
  if (m.role !== "control" && m.role !== "watch") return "role missing";
  if (!Array.isArray(m.arms)) return "arms missing";
  for (const a of m.arms) {
    if (!isObj(a) || !isStr(a.name) || (a.hand !== "left" && a.hand !== "right")) {
      return "bad arm_info";
    }
  }
  if (!Array.isArray(m.sensors)) return "sensors missing";
  for (const s of m.sensors) {
    if (!isObj(s) || !isStr(s.name) || !isStr(s.arm) || !isStr(s.kind) ||
        !isInt(s.marker_count) || s.marker_count < 0) {
      return "bad sensor_info";
    }
  }
  if (m.cameras !== undefined && !Array.isArray(m.cameras)) return "bad cameras";
  if (!isNum(m.state_hz)) return "state_hz missing";
  if (!isPose(m.T_xr_world)) return "T_xr_world missing or not finite";
  if (m.simulated !== undefined && !isBool(m.simulated)) return "bad simulated";
  if (m.twin !== undefined && !isBool(m.twin)) return "bad twin";
  return null;
}

const SHAPES = new Set(["plane", "sphere", "capsule", "ellipsoid", "cylinder", "box", "mesh"]);

function checkScene(m) {
  if (m.frame !== "world") return "scene frame is not world";
  if (!Array.isArray(m.bodies) || !Array.isArray(m.elements) || !Array.isArray(m.moving)) {
    return "scene without bodies, elements or moving";
  }
  const meshes = m.meshes === undefined ? [] : m.meshes;
  if (!Array.isArray(meshes)) return "bad meshes";
  const n = m.bodies.length;
  for (const b of m.bodies) {
    if (!isObj(b) || !isStr(b.name) || !isStr(b.role) || !isBool(b.moving) || !isPose(b.T_world_body)) {
      return "bad scene body";
    }
  }
  for (const e of m.elements) {
    if (!isObj(e) || !isInt(e.body) || e.body < 0 || e.body >= n || !SHAPES.has(e.shape) ||
        !finiteArray(e.size, 3) || !finiteArray(e.rgba, 4) || !isPose(e.T_body_element)) {
      return "bad scene element";
    }
    if (e.shape === "mesh" && !(isInt(e.mesh) && e.mesh >= 0 && e.mesh < meshes.length)) {
      return "scene mesh element without its mesh";
    }
  }
  for (const k of m.moving) if (!isInt(k) || k < 0 || k >= n) return "bad scene moving index";
  for (const mesh of meshes) {
    if (!isObj(mesh) || !isInt(mesh.vertex_count) || !isInt(mesh.face_count) ||
        !isStr(mesh.vertices_b64) || !isStr(mesh.faces_b64)) return "bad scene mesh";
  }
  return null;
}

function checkState(m) {
  if (!isNum(m.t_server_ns)) return "t_server_ns missing";
  if (!isObj(m.arms)) return "arms missing";
  for (const name in m.arms) {
    const a = m.arms[name];
    if (!isObj(a)) return `arm ${name} not an object`;
    if (!isPose(a.T_xr_tcp)) return `arm ${name}: T_xr_tcp missing or not finite`;
    if (!isNum(a.gripper_width_m)) return `arm ${name}: gripper_width_m missing or not finite`;
    if (!isBool(a.engaged) || !isBool(a.holding)) return `arm ${name}: engaged/holding missing`;
    if (a.fault !== undefined && !isStr(a.fault)) return `arm ${name}: bad fault`;
    if (a.tcp_force_n !== undefined && !isNum(a.tcp_force_n)) return `arm ${name}: bad tcp_force_n`;
    if (a.driver !== undefined && !DRIVERS.has(a.driver)) return `arm ${name}: bad driver`;
  }
  const r = m.recording;
  if (!isObj(r) || !isStr(r.state) || !isInt(r.episode)) return "recording missing";
  if (r.saved !== undefined && !isInt(r.saved)) return "recording.saved not an int";
  if (r.elapsed_s !== undefined && !isNum(r.elapsed_s)) return "recording.elapsed_s not finite";
  if (m.controller_id !== null && m.controller_id !== undefined && !isInt(m.controller_id)) {
    return "bad controller_id";
  }
  const e = m.echo;
  if (e !== null && e !== undefined) {
    if (!isObj(e) || !isInt(e.seq) || !isNum(e.t_client_ms) || !isNum(e.held_ms)) {
      return "bad echo";
    }
  }
  return null;
}

const DRIVERS = new Set(["teleop", "policy", "hold"]);
const MAX_PLAN_POINTS = 1024;

function checkPlan(m) {
  if (!isStr(m.arm) || !isInt(m.index)) return "plan without arm or index";
  if (!Array.isArray(m.points_xr) || m.points_xr.length > MAX_PLAN_POINTS) return "bad plan points";
  for (const p of m.points_xr) if (!finiteArray(p, 3)) return "plan point not 3 finite numbers";
  if (!isNum(m.age_ms) || !isNum(m.rate_hz)) return "plan without age_ms or rate_hz";
  return null;
}

function checkEvent(m) {
  if (!isStr(m.name)) return "event without a name";
  if (m.detail !== undefined && !isObj(m.detail)) return "event detail not an object";
  if (m.name === "calibration") {
    const d = m.detail || {};
    if (!isPose(d.T_xr_world)) return "calibration event without a finite T_xr_world";
  }
  return null;
}

const CHECKS = {
  welcome: checkWelcome,
  scene: checkScene,
  state: checkState,
  plan: checkPlan,
  pong: (m) => (isNum(m.t_client_ms) ? null : "pong without t_client_ms"),
  event: checkEvent,
  error: (m) => (isStr(m.code) ? null : "error without a code"),
};

/** Parse and validate a text frame: a message object, or a Bad. */
export function decodeText(text) {
  let m;
  try {
    m = JSON.parse(text); // Python's NaN literal makes this throw: dropped below
  } catch (err) {
    return new Bad(`not JSON (${String(err.message || err).slice(0, 60)})`);
  }
  if (!isObj(m) || !isStr(m.type)) return new Bad("not a typed object");
  const check = CHECKS[m.type];
  if (!check) return new Bad(`unknown message type "${m.type.slice(0, 30)}"`, m.type);
  let why;
  try {
    why = check(m);
  } catch (err) {
    why = `invalid (${err && err.message})`;
  }
  return why === null ? m : new Bad(why, m.type);
}

const _decoder = new TextDecoder();

/**
 * Decode a binary frame (ArrayBuffer): {kind, name, tCaptureNs, tSendNs, index, count,
 * arrows: Float32Array (count * 7) | null, jpeg: Uint8Array | null,
 * twin: Float32Array (count * 7: p, q_xyzw) | null, visible: Uint8Array (bits) | null,
 * elements: number}, or a Bad. The views alias the buffer (no copy).
 */
export function decodeBinary(buf) {
  if (!(buf instanceof ArrayBuffer)) return new Bad("binary frame is not an ArrayBuffer", "binary");
  if (buf.byteLength < HEADER_BYTES) return new Bad("binary frame shorter than its header", "binary");
  const dv = new DataView(buf);
  for (let i = 0; i < 4; i++) {
    if (dv.getUint8(i) !== MAGIC[i]) return new Bad("binary frame without the TACT magic", "binary");
  }
  const kind = dv.getUint8(4);
  const schema = dv.getUint8(5);
  if (schema !== SCHEMA) return new Bad(`binary frame of schema ${schema}, expected ${SCHEMA}`, "binary");
  const nameLen = dv.getUint16(6, true);
  const count = dv.getUint32(28, true);
  const start = HEADER_BYTES + ((nameLen + 3) & ~3);
  if (start > buf.byteLength) return new Bad("binary frame name runs past its end", "binary");
  const name = _decoder.decode(new Uint8Array(buf, HEADER_BYTES, nameLen));
  const frame = {
    kind, name, count,
    tCaptureNs: dv.getBigInt64(8, true),
    tSendNs: dv.getBigInt64(16, true),
    index: dv.getUint32(24, true),
    arrows: null,
    jpeg: null,
    twin: null,
    visible: null,
    elements: 0,
  };
  const payload = buf.byteLength - start;
  if (kind === KIND_ARROWS) {
    if (payload !== count * ARROW_FLOATS * 4) return new Bad(`arrows ${name}: length does not match count`, "arrows");
    const a = new Float32Array(buf, start, count * ARROW_FLOATS);
    for (let i = 0; i < a.length; i++) {
      if (!Number.isFinite(a[i])) return new Bad(`arrows ${name}: non-finite value`, "arrows");
    }
    frame.arrows = a;
  } else if (kind === KIND_JPEG) {
    if (payload !== count) return new Bad(`camera ${name}: length does not match count`, "camera");
    frame.jpeg = new Uint8Array(buf, start, count);
  } else if (kind === KIND_TWIN) {
    const poseBytes = count * TWIN_FLOATS * 4;
    if (payload < poseBytes + 4) return new Bad("twin: shorter than its poses", "twin");
    const elements = dv.getUint32(start + poseBytes, true);
    const bitBytes = (elements + 7) >> 3;
    if (payload !== poseBytes + 4 + ((bitBytes + 3) & ~3)) return new Bad("twin: length does not match its counts", "twin");
    const a = new Float32Array(buf, start, count * TWIN_FLOATS);
    for (let i = 0; i < a.length; i++) {
      if (!Number.isFinite(a[i])) return new Bad("twin: non-finite pose", "twin");
    }
    frame.twin = a;
    frame.elements = elements;
    frame.visible = new Uint8Array(buf, start + poseBytes + 4, bitBytes);
  } else {
    return new Bad(`unknown binary kind ${kind}`, "binary");
  }
  return frame;
}

// ----------------------------------------------------------------------------- uplink

export function helloMessage(wantControl, detail = "") {
  return JSON.stringify({
    type: "hello", schema: SCHEMA, client: `${CLIENT_NAME} ${detail}`.trim().slice(0, 100),
    want_control: wantControl,
  });
}

export function pingMessage(tClientMs) {
  return JSON.stringify({ type: "ping", t_client_ms: tClientMs });
}

export function commandMessage(name, arm = null) {
  return JSON.stringify({ type: "command", name, arm });
}

export function calibrationSetMessage(pose) {
  return JSON.stringify({ type: "calibration", action: "set", T_xr_world: pose });
}

export function calibrationResetMessage() {
  return JSON.stringify({ type: "calibration", action: "reset" });
}

function newHand() {
  return {
    tracked: false,
    position: [0, 0, 0],
    quaternion_xyzw: [0, 0, 0, 1],
    trigger: 0,
    grip: 0,
    buttons: { trigger: false, grip: false, thumbstick: false, primary: false, secondary: false },
    thumbstick: [0, 0],
  };
}

/**
 * The `xr_frame` uplink, one object reused every frame: fill `hands.left/right` in place,
 * then `encode()`. Only the JSON string is allocated per frame.
 */
export class XRFrameMessage {
  constructor() {
    this.msg = { type: "xr_frame", seq: 0, t_client_ms: 0, hands: { left: newHand(), right: newHand() } };
    this.seq = 0;
  }

  hand(side) { return this.msg.hands[side]; }

  encode(tClientMs) {
    this.msg.seq = this.seq++;
    this.msg.t_client_ms = tClientMs;
    return JSON.stringify(this.msg);
  }
}

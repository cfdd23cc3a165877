// The digital twin: the server's `scene` (every visible geom of the arms, the table and the
// task objects) drawn under the calibrated robot world frame, its moving bodies posed by the
// kind-3 frames. The page never computes kinematics: the server says where each body is.
//
// Modes: "opaque" (VR, desktop, AR with the simulator), "ghost" (translucent: over a real arm,
// a right calibration makes it cover the arm) and "off".

import * as THREE from "three";

export const TWIN_MODES = ["opaque", "ghost", "off"];
const GHOST_OPACITY = 0.35;
const PLANE_DEFAULT_HALF_M = 3; // MuJoCo's "infinite" plane (size 0)

/** What the twin shows: the user's choice, else opaque, except off in AR over a real arm;
 * while calibrating an "off" twin shows as a ghost, to line up with the real arm. */
export function chooseTwinMode({ choice, ar, simulated, calibrating }) {
  let mode = choice || (ar && !simulated ? "off" : "opaque");
  if (mode === "off" && calibrating) mode = "ghost";
  return mode;
}

function bytesOf(b64) {
  const raw = atob(b64);
  const out = new Uint8Array(raw.length);
  for (let i = 0; i < raw.length; i++) out[i] = raw.charCodeAt(i);
  return out.buffer;
}

/** A three.js geometry for one element (MuJoCo sizes; z is the axis of capsules and cylinders). */
function geometryOf(e, meshes) {
  const [a, b, c] = e.size;
  switch (e.shape) {
    case "box":
      return new THREE.BoxGeometry(2 * a, 2 * b, 2 * c);
    case "sphere":
      return new THREE.SphereGeometry(a, 20, 14);
    case "ellipsoid":
      return new THREE.SphereGeometry(1, 20, 14).scale(a, b, c);
    case "capsule":
      return new THREE.CapsuleGeometry(a, 2 * b, 6, 16).rotateX(Math.PI / 2);
    case "cylinder":
      return new THREE.CylinderGeometry(a, a, 2 * b, 24).rotateX(Math.PI / 2);
    case "plane":
      return new THREE.PlaneGeometry(2 * (a || PLANE_DEFAULT_HALF_M), 2 * (b || PLANE_DEFAULT_HALF_M));
    case "mesh": {
      const m = meshes[e.mesh];
      const g = new THREE.BufferGeometry();
      const v = new Float32Array(bytesOf(m.vertices_b64));
      const f = new Uint32Array(bytesOf(m.faces_b64));
      if (v.length !== 3 * m.vertex_count || f.length !== 3 * m.face_count) {
        throw new Error("scene mesh data does not match its counts");
      }
      g.setAttribute("position", new THREE.BufferAttribute(v, 3));
      g.setIndex(new THREE.BufferAttribute(f, 1));
      g.computeVertexNormals();
      return g;
    }
    default:
      throw new Error(`unknown shape ${e.shape}`);
  }
}

function setPose(obj, pose) {
  const p = pose.position, q = pose.quaternion_xyzw;
  obj.position.set(p[0], p[1], p[2]);
  obj.quaternion.set(q[0], q[1], q[2], q[3]).normalize();
}

export class Twin {
  /** parent: the robot world frame group (its matrix is T_xr_world). */
  constructor(parent) {
    this.root = new THREE.Group();
    this.root.name = "twin";
    this.root.visible = false;
    parent.add(this.root);
    this.bodies = []; // {name, role, arm, object}
    this.elements = []; // {mesh, alpha, floor, shown}
    this.materials = []; // shared by the elements of one colour
    this.moving = []; // Object3D per pose of a kind-3 frame
    this.mode = "off";
    this.ar = false;
    this.frames = 0;
    this.built = false;
  }

  /** Build from a validated `scene` message (replaces what was there). */
  build(scene) {
    this.clear();
    for (const b of scene.bodies) {
      const g = new THREE.Group();
      g.name = `body:${b.name}`;
      setPose(g, b.T_world_body);
      this.root.add(g);
      this.bodies.push({ name: b.name, role: b.role, arm: b.arm || null, object: g });
    }
    // one material per colour: the arm's links share theirs, so a frame switches material
    // (uniform uploads) a few times instead of once per element
    const materials = new Map();
    for (const e of scene.elements) {
      const alpha = e.rgba[3];
      const side = e.shape === "plane" ? THREE.DoubleSide : THREE.FrontSide;
      const key = `${e.rgba.join(",")}|${side}`;
      let material = materials.get(key);
      if (!material) {
        material = new THREE.MeshStandardMaterial({
          color: new THREE.Color(e.rgba[0], e.rgba[1], e.rgba[2]), roughness: 0.75, metalness: 0.05, side,
        });
        material.userData.alpha = alpha;
        materials.set(key, material);
      }
      const mesh = new THREE.Mesh(geometryOf(e, scene.meshes || []), material);
      mesh.name = `twin:${e.name || e.shape}`;
      setPose(mesh, e.T_body_element);
      mesh.matrixAutoUpdate = false; // fixed on its body: composed once, not every frame
      mesh.updateMatrix();
      const body = this.bodies[e.body];
      body.object.add(mesh);
      // the floor plane stands in for the real floor: not drawn over passthrough
      const floor = e.shape === "plane" && body.role === "world";
      this.elements.push({ mesh, alpha, floor, shown: true });
    }
    this.materials = [...materials.values()];
    this.moving = scene.moving.map((k) => this.bodies[k].object);
    this.built = true;
    this.frames = 0;
    this._applyMode();
  }

  clear() {
    for (const e of this.elements) e.mesh.geometry.dispose();
    for (const m of this.materials) m.dispose();
    this.materials = [];
    for (const b of this.bodies) b.object.removeFromParent();
    this.bodies = [];
    this.elements = [];
    this.moving = [];
    this.built = false;
  }

  /** A decoded kind-3 frame: poses of the moving bodies, visibility bits of the elements. */
  apply(frame) {
    if (!this.built) return false;
    const a = frame.twin;
    const n = Math.min(frame.count, this.moving.length);
    for (let k = 0, o = 0; k < n; k++, o += 7) {
      const obj = this.moving[k];
      obj.position.set(a[o], a[o + 1], a[o + 2]);
      obj.quaternion.set(a[o + 3], a[o + 4], a[o + 5], a[o + 6]).normalize();
    }
    const bits = frame.visible;
    const m = Math.min(frame.elements, this.elements.length);
    for (let i = 0; i < m; i++) {
      const shown = (bits[i >> 3] >> (i & 7)) & 1;
      const e = this.elements[i];
      if (e.shown !== !!shown) {
        e.shown = !!shown;
        e.mesh.visible = this._visible(e);
      }
    }
    this.frames++;
    return true;
  }

  /** mode: "opaque" | "ghost" | "off"; ar: passthrough (the floor plane is hidden). */
  setMode(mode, ar = this.ar) {
    if (!TWIN_MODES.includes(mode)) throw new Error(`unknown twin mode ${mode}`);
    this.mode = mode;
    this.ar = ar;
    this._applyMode();
  }

  _visible(e) {
    return e.shown && !(e.floor && this.ar) && e.alpha > 0;
  }

  _applyMode() {
    const ghost = this.mode === "ghost";
    for (const m of this.materials) {
      const opacity = ghost ? GHOST_OPACITY * m.userData.alpha : m.userData.alpha;
      m.transparent = opacity < 1;
      m.opacity = opacity;
      m.depthWrite = !ghost;
      m.needsUpdate = true;
    }
    for (const e of this.elements) e.mesh.visible = this._visible(e);
    this.root.visible = this.built && this.mode !== "off";
  }

  /** Bodies drawn (0 when the twin is off or not built). */
  bodyCount() {
    return this.root.visible ? this.bodies.length : 0;
  }

  /** Elements drawn now (hidden ones - an erased mark, the floor in AR - not counted). */
  elementCount() {
    if (!this.root.visible) return 0;
    let n = 0;
    for (const e of this.elements) if (e.mesh.visible) n++;
    return n;
  }

  /** A body's origin in local-floor (as drawn), or null. */
  bodyWorldPosition(name) {
    const b = this.bodies.find((x) => x.name === name);
    if (!b) return null;
    b.object.updateWorldMatrix(true, false);
    const p = new THREE.Vector3().setFromMatrixPosition(b.object.matrixWorld);
    return [p.x, p.y, p.z];
  }

  /** Bounding box (local-floor) of the arms and the task objects, or null before a build. */
  taskBounds() {
    if (!this.built) return null;
    this.root.updateWorldMatrix(true, true);
    const box = new THREE.Box3();
    for (const b of this.bodies) if (b.role !== "world") box.expandByObject(b.object);
    return box.isEmpty() ? null : box;
  }
}

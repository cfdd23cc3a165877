// Many arrows drawn as two InstancedMesh (shafts and heads): two draw calls per field.
//
// An arrow goes from `start` along `vec` (both in the parent group's frame, metres). The
// per-arrow instance matrices and colours are written straight into the instanced
// buffers: no Matrix4, no Vector3, no allocation per arrow or per frame.

import * as THREE from "three";

const EPS = 1e-9;

/** Colour for a length fraction t in [0, 1]: blue -> cyan -> green -> yellow -> red. */
export function lengthColor(t, out, offset) {
  const x = t <= 0 ? 0 : t >= 1 ? 1 : t;
  // piecewise-linear "turbo-like" ramp, cheap and monotone in hue
  let r, g, b;
  if (x < 0.25) { r = 0.1; g = 0.35 + 2.6 * x; b = 1.0; }
  else if (x < 0.5) { r = 0.1; g = 1.0; b = 1.0 - 3.6 * (x - 0.25); }
  else if (x < 0.75) { r = 0.1 + 3.6 * (x - 0.5); g = 1.0; b = 0.1; }
  else { r = 1.0; g = 1.0 - 3.6 * (x - 0.75); b = 0.1; }
  out[offset] = r; out[offset + 1] = g; out[offset + 2] = b;
}

function unitCylinder(radialSegments) {
  // radius 1, from y = 0 to y = 1
  const g = new THREE.CylinderGeometry(1, 1, 1, radialSegments, 1, false);
  g.translate(0, 0.5, 0);
  return g;
}

function unitCone(radialSegments) {
  // base radius 1 at y = 0, tip at y = 1
  const g = new THREE.ConeGeometry(1, 1, radialSegments, 1, false);
  g.translate(0, 0.5, 0);
  return g;
}

/**
 * A fixed-capacity field of arrows.
 *
 * Options (metres): shaftRadius, headRadius, headLength (max head length; shorter arrows
 * get a proportionally shorter head), minLength (arrows shorter than this are drawn as a
 * small stub so every marker stays visible), colorMaxLength (length that maps to red).
 */
export class ArrowField {
  constructor(capacity, {
    shaftRadius = 0.0006, headRadius = 0.0014, headLength = 0.003, minLength = 0.0008,
    colorMaxLength = 0.01, radialSegments = 8, name = "arrows",
  } = {}) {
    this.capacity = capacity;
    this.count = 0;
    this.shaftRadius = shaftRadius;
    this.headRadius = headRadius;
    this.headLength = headLength;
    this.minLength = minLength;
    this.colorMaxLength = colorMaxLength;

    const material = new THREE.MeshLambertMaterial({ color: 0xffffff });
    this.shafts = new THREE.InstancedMesh(unitCylinder(radialSegments), material, capacity);
    this.heads = new THREE.InstancedMesh(unitCone(radialSegments), material, capacity);
    this.group = new THREE.Group();
    this.group.name = name;
    this.meshes = [this.shafts, this.heads];
    for (const m of this.meshes) {
      m.instanceMatrix.setUsage(THREE.DynamicDrawUsage);
      m.instanceColor = new THREE.InstancedBufferAttribute(new Float32Array(capacity * 3), 3);
      m.instanceColor.setUsage(THREE.DynamicDrawUsage);
      m.frustumCulled = false; // instances move every frame; the geometry bound is meaningless
      m.count = 0;
      this.group.add(m);
    }
  }

  /** Number of arrows currently drawn (0 when the group is hidden). */
  drawnCount() {
    return this.group.visible ? this.count : 0;
  }

  setCount(n) {
    const c = Math.max(0, Math.min(n | 0, this.capacity));
    this.count = c;
    this.shafts.count = c;
    this.heads.count = c;
  }

  /**
   * Write arrow i. (sx, sy, sz): start; (vx, vy, vz): vector to the arrow tip; heat: colour
   * in [0, 1] (length / hottest length); a negative heat colours by length/colorMaxLength.
   * Called for every arrow of every frame that has new data: keep it allocation-free.
   */
  setArrow(i, sx, sy, sz, vx, vy, vz, heat = -1) {
    let len = Math.sqrt(vx * vx + vy * vy + vz * vz);
    // unit direction (y axis of the instance); default +z (out of the gel) for stubs
    let dx, dy, dz;
    if (len > EPS) { dx = vx / len; dy = vy / len; dz = vz / len; }
    else { dx = 0; dy = 0; dz = 1; }
    const colorLen = len;
    if (len < this.minLength) len = this.minLength;

    // orthonormal basis (ax, dir, bz): ax = normalize(dir x ref), bz = ax x dir
    let rx, ry, rz;
    if (Math.abs(dy) < 0.9) { rx = 0; ry = 1; rz = 0; } else { rx = 1; ry = 0; rz = 0; }
    let ax = dy * rz - dz * ry, ay = dz * rx - dx * rz, az = dx * ry - dy * rx;
    const an = Math.sqrt(ax * ax + ay * ay + az * az);
    ax /= an; ay /= an; az /= an;
    const bx = ay * dz - az * dy, by = az * dx - ax * dz, bz = ax * dy - ay * dx;

    let headLen = this.headLength;
    if (headLen > 0.45 * len) headLen = 0.45 * len;
    const shaftLen = len - headLen;
    const headR = Math.min(this.headRadius, Math.max(headLen * 0.6, this.shaftRadius * 1.5));
    const sr = this.shaftRadius;

    const o = i * 16;
    let m = this.shafts.instanceMatrix.array;
    m[o] = ax * sr; m[o + 1] = ay * sr; m[o + 2] = az * sr; m[o + 3] = 0;
    m[o + 4] = dx * shaftLen; m[o + 5] = dy * shaftLen; m[o + 6] = dz * shaftLen; m[o + 7] = 0;
    m[o + 8] = bx * sr; m[o + 9] = by * sr; m[o + 10] = bz * sr; m[o + 11] = 0;
    m[o + 12] = sx; m[o + 13] = sy; m[o + 14] = sz; m[o + 15] = 1;

    m = this.heads.instanceMatrix.array;
    m[o] = ax * headR; m[o + 1] = ay * headR; m[o + 2] = az * headR; m[o + 3] = 0;
    m[o + 4] = dx * headLen; m[o + 5] = dy * headLen; m[o + 6] = dz * headLen; m[o + 7] = 0;
    m[o + 8] = bx * headR; m[o + 9] = by * headR; m[o + 10] = bz * headR; m[o + 11] = 0;
    m[o + 12] = sx + dx * shaftLen; m[o + 13] = sy + dy * shaftLen; m[o + 14] = sz + dz * shaftLen;
    m[o + 15] = 1;

    const c = i * 3;
    const t = heat >= 0 ? heat : colorLen / this.colorMaxLength;
    lengthColor(t, this.shafts.instanceColor.array, c);
    const hc = this.heads.instanceColor.array;
    const sc = this.shafts.instanceColor.array;
    hc[c] = sc[c]; hc[c + 1] = sc[c + 1]; hc[c + 2] = sc[c + 2];
  }

  /** Mark the buffers dirty after a batch of setArrow calls (a few KiB upload). */
  commit() {
    for (let k = 0; k < 2; k++) {
      const mesh = this.meshes[k];
      mesh.instanceMatrix.needsUpdate = true;
      mesh.instanceColor.needsUpdate = true;
    }
  }

  dispose() {
    this.shafts.geometry.dispose();
    this.heads.geometry.dispose();
    this.shafts.material.dispose();
    this.shafts.dispose();
    this.heads.dispose();
  }
}

/** One arrow as a plain mesh pair (the wrench: force and torque), same geometry conventions. */
export class SingleArrow {
  constructor(color, { shaftRadius = 0.003, headRadius = 0.008, headLength = 0.018 } = {}) {
    this.field = new ArrowField(1, {
      shaftRadius, headRadius, headLength, minLength: 0, colorMaxLength: 1, radialSegments: 12,
    });
    this.field.setCount(1);
    this.color = new THREE.Color(color);
    this.group = this.field.group;
  }

  set(sx, sy, sz, vx, vy, vz) {
    const len = Math.sqrt(vx * vx + vy * vy + vz * vz);
    this.group.visible = len > 1e-4;
    if (!this.group.visible) return;
    this.field.setArrow(0, sx, sy, sz, vx, vy, vz);
    for (let k = 0; k < 2; k++) {
      const a = this.field.meshes[k].instanceColor.array;
      a[0] = this.color.r; a[1] = this.color.g; a[2] = this.color.b;
    }
    this.field.commit();
  }
}

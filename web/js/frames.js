// Frame conventions on the page (docs/conventions.md, docs/protocol.md).
//
// Everything the page draws and sends is in WebXR `local-floor` (y up, -z forward).
// The server maps robot poses through the stored calibration before sending them
// (`T_xr_tcp`), so the page never converts robot frames itself. The calibration is
// `T_xr_world`: the pose of the robot world frame (z up) in local-floor. Quaternions are
// [x, y, z, w] here and on the wire.
//
// During calibration the user moves a candidate T'_xr_world; the arms are drawn through
// the delta T'_xr_world * inv(T_xr_world) so the TCP sphere moves with the frame until
// the server adopts the new calibration.

import * as THREE from "three";

/** A wire pose {position, quaternion_xyzw} into a Matrix4 (no allocation). */
export function poseToMatrix(pose, out) {
  const p = pose.position, q = pose.quaternion_xyzw;
  _q.set(q[0], q[1], q[2], q[3]).normalize();
  _p.set(p[0], p[1], p[2]);
  return out.compose(_p, _q, _one);
}

/** A Matrix4 (rigid) into a wire pose {position, quaternion_xyzw}. */
export function matrixToPose(m) {
  m.decompose(_p, _q, _s);
  return {
    position: [_p.x, _p.y, _p.z],
    quaternion_xyzw: [_q.x, _q.y, _q.z, _q.w],
  };
}

/** Keep only the rotation about local-floor +y (yaw) of a quaternion, in place. */
export function yawOnly(q) {
  // swing-twist decomposition about y: twist = normalize(0, qy, 0, qw)
  const n = Math.hypot(q.y, q.w);
  if (n < 1e-9) return q.set(0, 0, 0, 1);
  return q.set(0, q.y / n, 0, q.w / n);
}

const _p = new THREE.Vector3();
const _q = new THREE.Quaternion();
const _s = new THREE.Vector3();
const _one = new THREE.Vector3(1, 1, 1);

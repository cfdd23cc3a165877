// The three.js scene: renderer, desktop camera, the robot world frame, one view per arm (TCP
// sphere, tactile arrow fields, wrench arrows) and the camera panels' parents.
//
// Scene graph (frames in brackets; docs/protocol.md: server poses are in local-floor):
//   scene [local-floor]
//     camera                      head pose in XR; children are head-locked (HUD, panels)
//     worldFrame [robot world]    matrix = T_xr_world (shown / edited in calibration)
//       twin                      the server's scene; bodies posed by kind-3 frames (twin.js)
//     armsRoot                    identity, or the calibration delta while calibrating
//       arm.tcp [tcp]             T_xr_tcp from `state`
//         sphere, tcp axes
//         sensor.field            arrows of each sensor of this arm (tcp frame)
//         wrench field            `<arm>/wrench`: arrow 0 force, arrow 1 torque

import * as THREE from "three";
import { OrbitControls } from "three/addons/controls/OrbitControls.js";
import { ArrowField } from "./arrows.js";
import { PolicyPlans } from "./plan.js";
import { Twin } from "./twin.js";

export const TCP_SPHERE_RADIUS_M = 0.01;

function axes(length, radius) {
  const g = new THREE.Group();
  const colors = [0xff3b30, 0x34c759, 0x0a84ff];
  const geom = new THREE.CylinderGeometry(radius, radius, length, 8);
  geom.translate(0, length / 2, 0);
  for (let k = 0; k < 3; k++) {
    const m = new THREE.Mesh(geom, new THREE.MeshBasicMaterial({ color: colors[k] }));
    if (k === 0) m.rotation.z = -Math.PI / 2; // +y -> +x
    if (k === 2) m.rotation.x = Math.PI / 2; // +y -> +z
    g.add(m);
  }
  return g;
}

const TACTILE_STYLE = {
  shaftRadius: 0.00035, headRadius: 0.0009, headLength: 0.0018, minLength: 0.0007,
};
const WRENCH_STYLE = {
  shaftRadius: 0.0025, headRadius: 0.007, headLength: 0.016, minLength: 0,
  radialSegments: 12,
};
const WRENCH_COLORS = [[1.0, 0.27, 0.23], [0.75, 0.35, 0.95]]; // force red, torque purple

/** The arrows of one sensor stream, drawn under the TCP group of its arm. */
export class SensorView {
  /** info: welcome `sensor_info` ({name, arm, kind, rate_hz, marker_count}). */
  constructor(info) {
    this.name = info.name;
    this.arm = info.arm;
    this.kind = info.kind;
    this.isWrench = info.kind === "force";
    this.markerCount = info.marker_count | 0;
    const capacity = this.isWrench ? 2 : Math.max(1, this.markerCount);
    this.field = new ArrowField(capacity, {
      ...(this.isWrench ? WRENCH_STYLE : TACTILE_STYLE), name: `arrows:${info.name}`,
    });
    this.field.group.visible = false; // until the first frame arrives
    this.stale = false;
    this.frames = 0;
    this.lastIndex = -1;
    this.tCaptureNs = 0n;
  }

  /**
   * Draw `count` records of 7 float32 [sx, sy, sz, ex, ey, ez, heat] (tcp frame, m).
   * The caller has already checked the values are finite.
   */
  apply(rec, count) {
    const n = Math.min(count, this.field.capacity);
    const f = this.field;
    f.setCount(n);
    for (let i = 0, o = 0; i < n; i++, o += 7) {
      const sx = rec[o], sy = rec[o + 1], sz = rec[o + 2];
      f.setArrow(i, sx, sy, sz, rec[o + 3] - sx, rec[o + 4] - sy, rec[o + 5] - sz, rec[o + 6]);
    }
    if (this.isWrench) {
      // fixed colours; a zero vector hides the arrow
      for (let i = 0; i < n; i++) {
        const o = 7 * i;
        const dx = rec[o + 3] - rec[o], dy = rec[o + 4] - rec[o + 1], dz = rec[o + 5] - rec[o + 2];
        const hidden = dx * dx + dy * dy + dz * dz < 1e-8;
        for (let k = 0; k < 2; k++) {
          const mesh = f.meshes[k];
          const c = mesh.instanceColor.array;
          const col = WRENCH_COLORS[i];
          c[3 * i] = col[0]; c[3 * i + 1] = col[1]; c[3 * i + 2] = col[2];
          if (hidden) {
            const m = mesh.instanceMatrix.array;
            for (let j = 0; j < 12; j++) m[16 * i + j] = 0;
          }
        }
      }
    }
    f.commit();
    f.group.visible = !this.stale;
    this.frames++;
  }

  setStale(stale) {
    this.stale = stale;
    if (this.frames > 0) this.field.group.visible = !stale;
  }

  drawnCount() {
    return this.field.drawnCount();
  }

  dispose() { this.field.dispose(); }
}

/** One arm: TCP pose, sphere, its sensors. */
export class ArmView {
  constructor(name) {
    this.name = name;
    this.tcp = new THREE.Group();
    this.tcp.name = `tcp:${name}`;
    this.tcp.visible = false; // until the first pose arrives
    this.sphere = new THREE.Mesh(
      new THREE.SphereGeometry(TCP_SPHERE_RADIUS_M, 24, 16),
      // translucent: during calibration the real TCP must show through it
      new THREE.MeshLambertMaterial({
        color: 0xffffff, emissive: 0x666666, transparent: true, opacity: 0.55, depthWrite: false,
      }),
    );
    this.sphere.name = `sphere:${name}`;
    this.tcp.add(this.sphere);
    this.tcp.add(axes(0.04, 0.001));
    this.hasPose = false;
    this.engaged = false;
  }

  /** T_xr_tcp from a `state` message's already-validated pose. */
  setPose(pose) {
    const p = pose.position, q = pose.quaternion_xyzw;
    this.tcp.position.set(p[0], p[1], p[2]);
    this.tcp.quaternion.set(q[0], q[1], q[2], q[3]).normalize();
    this.tcp.visible = true;
    this.hasPose = true;
  }
}

export class Viewer {
  constructor(container) {
    const renderer = new THREE.WebGLRenderer({ antialias: true, alpha: true });
    renderer.setPixelRatio(Math.min(window.devicePixelRatio, 2));
    renderer.xr.enabled = true;
    renderer.xr.setReferenceSpaceType("local-floor");
    container.appendChild(renderer.domElement);
    this.renderer = renderer;
    this.container = container;

    const scene = new THREE.Scene();
    this.scene = scene;
    this.background = new THREE.Color(0x1b1d22);
    scene.background = this.background;
    scene.add(new THREE.HemisphereLight(0xffffff, 0x444444, 2.2));
    const sun = new THREE.DirectionalLight(0xffffff, 1.2);
    sun.position.set(1, 3, 2);
    scene.add(sun);

    const camera = new THREE.PerspectiveCamera(60, 1, 0.01, 50);
    camera.position.set(0.0, 1.5, 0.3);
    scene.add(camera); // children of the camera are head-locked in XR too
    this.camera = camera;

    this.controls = new OrbitControls(camera, renderer.domElement);
    this.controls.target.set(0, 0.9, -0.6);
    this.controls.update();

    // desktop-only helper (hidden in passthrough AR)
    this.grid = new THREE.GridHelper(4, 40, 0x3a3f47, 0x2a2e35);
    scene.add(this.grid);

    this.worldFrame = new THREE.Group();
    this.worldFrame.name = "worldFrame";
    this.worldFrame.matrixAutoUpdate = false;
    this.worldFrame.add(axes(0.15, 0.004));
    scene.add(this.worldFrame);
    this.twin = new Twin(this.worldFrame);

    this.armsRoot = new THREE.Group();
    this.armsRoot.name = "armsRoot";
    this.armsRoot.matrixAutoUpdate = false;
    scene.add(this.armsRoot);
    this.plans = new PolicyPlans(this.armsRoot);

    /** @type {Map<string, ArmView>} */
    this.arms = new Map();
    /** @type {Map<string, SensorView>} */
    this.sensors = new Map();
    this.desktopAimed = false;

    this.onResize = () => {
      if (renderer.xr.isPresenting) return;
      const w = container.clientWidth || window.innerWidth;
      const h = container.clientHeight || window.innerHeight;
      camera.aspect = w / Math.max(1, h);
      camera.updateProjectionMatrix();
      renderer.setSize(w, h);
    };
    window.addEventListener("resize", this.onResize);
    this.onResize();
  }

  /** Passthrough AR: transparent background, no grid. */
  setPassthrough(on) {
    this.scene.background = on ? null : this.background;
    this.grid.visible = !on;
    this.renderer.setClearColor(0x000000, on ? 0 : 1);
  }

  arm(name) {
    let a = this.arms.get(name);
    if (!a) {
      a = new ArmView(name);
      this.arms.set(name, a);
      this.armsRoot.add(a.tcp);
    }
    return a;
  }

  /** Rebuild arms and sensors from a `welcome` (arms, sensors). */
  setRig(arms, sensors) {
    for (const s of this.sensors.values()) {
      s.field.group.removeFromParent();
      s.dispose();
    }
    this.sensors.clear();
    for (const a of arms) this.arm(a.name);
    for (const info of sensors) {
      const view = new SensorView(info);
      this.arm(info.arm).tcp.add(view.field.group);
      this.sensors.set(info.name, view);
    }
  }

  /** Tactile arrows currently drawn (optical sensors; the wrench arrows are not counted). */
  arrowCount() {
    let n = 0;
    for (const s of this.sensors.values()) {
      if (s.isWrench) continue;
      const arm = this.arms.get(s.arm);
      if (arm && arm.tcp.visible) n += s.drawnCount();
    }
    return n;
  }

  /** Frame the robot and the task once (the twin, when there is one; else the first TCP). */
  maybeAimDesktop() {
    if (this.desktopAimed || this.renderer.xr.isPresenting) return;
    const twin = this.twin;
    if (twin.built && twin.mode !== "off") {
      if (twin.frames === 0) return; // its first poses are on the way
      this.scene.updateMatrixWorld();
      const box = twin.taskBounds();
      if (box) {
        this._frameBox(box);
        this.desktopAimed = true;
        return;
      }
    }
    for (const a of this.arms.values()) {
      if (!a.hasPose) continue;
      this.scene.updateMatrixWorld();
      const p = a.tcp.getWorldPosition(new THREE.Vector3());
      this.controls.target.copy(p);
      this.camera.position.set(p.x + 0.18, p.y + 0.15, p.z + 0.3);
      this.controls.update();
      this.desktopAimed = true;
      return;
    }
  }

  /** Look at `box` from the robot's front, above and to its right, all of it in view. */
  _frameBox(box) {
    const c = box.getCenter(new THREE.Vector3());
    const radius = 0.5 * box.getSize(new THREE.Vector3()).length();
    const half = THREE.MathUtils.degToRad(this.camera.fov / 2);
    const dist = (radius / Math.sin(Math.min(half, half * this.camera.aspect))) * 1.05;
    const m = this.worldFrame.matrixWorld;
    const ex = new THREE.Vector3().setFromMatrixColumn(m, 0).normalize();
    const ey = new THREE.Vector3().setFromMatrixColumn(m, 1).normalize();
    const ez = new THREE.Vector3().setFromMatrixColumn(m, 2).normalize();
    const dir = ex.multiplyScalar(1.0).addScaledVector(ey, -0.55).addScaledVector(ez, 0.65).normalize();
    this.camera.position.copy(c).addScaledVector(dir, dist);
    this.controls.target.copy(c);
    this.controls.update();
  }

  /** Whether the desktop camera has the robot and the task in view: the task bounds'
   * corners in normalised device coordinates, and the share of the view they span. */
  framing() {
    const box = this.twin.taskBounds();
    if (!box) return null;
    this.camera.updateMatrixWorld();
    let inView = true;
    const lo = [Infinity, Infinity], hi = [-Infinity, -Infinity];
    for (let i = 0; i < 8; i++) {
      const p = new THREE.Vector3(i & 1 ? box.max.x : box.min.x, i & 2 ? box.max.y : box.min.y,
        i & 4 ? box.max.z : box.min.z).project(this.camera);
      if (!(Math.abs(p.x) <= 1 && Math.abs(p.y) <= 1 && p.z < 1)) inView = false;
      lo[0] = Math.min(lo[0], p.x); lo[1] = Math.min(lo[1], p.y);
      hi[0] = Math.max(hi[0], p.x); hi[1] = Math.max(hi[1], p.y);
    }
    const span = Math.max(hi[0] - lo[0], hi[1] - lo[1]) / 2;
    return { aimed: this.desktopAimed, inView, span };
  }

  render() {
    this.renderer.render(this.scene, this.camera);
  }
}

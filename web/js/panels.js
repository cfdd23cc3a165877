// Camera streams as textured panels, placed in the world (a row in front of the user, in
// local-floor) or in head space (children of the camera). JPEG frames are decoded off the
// render loop with createImageBitmap; at most one decode per camera is in flight, and a
// newer frame that arrives meanwhile replaces the queued one.

import * as THREE from "three";

const PANEL_HEIGHT_M = { world: 0.3, head: 0.14 };

export class CameraPanels {
  constructor(scene, camera) {
    this.scene = scene;
    this.camera = camera;
    this.space = "world";
    this.worldRoot = new THREE.Group();
    this.worldRoot.name = "panels:world";
    this.worldRoot.position.set(0, 1.45, -1.1);
    scene.add(this.worldRoot);
    this.headRoot = new THREE.Group();
    this.headRoot.name = "panels:head";
    this.headRoot.position.set(0, 0.17, -0.85);
    camera.add(this.headRoot);
    /** @type {Map<string, object>} */
    this.panels = new Map();
    this.decoded = 0;
    this.dropped = 0;
    this.onError = () => {};
  }

  /** Create one panel per `camera_info` of the welcome (replacing earlier ones). */
  setCameras(infos) {
    for (const p of this.panels.values()) {
      p.mesh.removeFromParent();
      p.mesh.geometry.dispose();
      p.mesh.material.dispose();
      p.texture.dispose();
      if (p.bitmap) p.bitmap.close();
    }
    this.panels.clear();
    infos.forEach((info, i) => {
      const texture = new THREE.Texture();
      texture.colorSpace = THREE.SRGBColorSpace;
      texture.generateMipmaps = false;
      texture.minFilter = THREE.LinearFilter;
      texture.flipY = false; // ImageBitmaps ignore UNPACK_FLIP_Y: flipped at decode instead
      const mesh = new THREE.Mesh(
        new THREE.PlaneGeometry(1, 1),
        new THREE.MeshBasicMaterial({ map: texture, color: 0x333333, side: THREE.DoubleSide }),
      );
      mesh.name = `panel:${info.name}`;
      mesh.visible = false; // until the first frame
      this.panels.set(info.name, {
        name: info.name, index: i, mesh, texture, bitmap: null, busy: false, queued: null,
        aspect: 4 / 3, frames: 0,
      });
    });
    this.layout();
  }

  /**
   * Put the world row `distanceM` in front of the head, level, facing the user (called on
   * the first XR frame of a session, and from the page's "place panels" control).
   */
  placeInFront(headPosition, headQuaternion, distanceM = 1.1, drop = -0.12) {
    // forward = -z of the head, flattened to the floor plane
    const fx = -2 * (headQuaternion.x * headQuaternion.z + headQuaternion.w * headQuaternion.y);
    const fz = -(1 - 2 * (headQuaternion.x * headQuaternion.x + headQuaternion.y * headQuaternion.y));
    const n = Math.hypot(fx, fz) || 1;
    const yaw = Math.atan2(-fx / n, -fz / n);
    this.worldRoot.position.set(headPosition.x + (fx / n) * distanceM, headPosition.y - drop,
      headPosition.z + (fz / n) * distanceM);
    this.worldRoot.rotation.set(0, yaw, 0);
  }

  setSpace(space) {
    if (space !== "world" && space !== "head") throw new Error(`panel space ${space}?`);
    this.space = space;
    this.layout();
  }

  layout() {
    const root = this.space === "world" ? this.worldRoot : this.headRoot;
    const h = PANEL_HEIGHT_M[this.space];
    const n = this.panels.size;
    let x = 0;
    const widths = [];
    for (const p of this.panels.values()) widths.push(h * p.aspect);
    const gap = h * 0.08;
    const total = widths.reduce((a, b) => a + b, 0) + gap * Math.max(0, n - 1);
    x = -total / 2;
    let i = 0;
    for (const p of this.panels.values()) {
      const w = widths[i++];
      root.add(p.mesh);
      p.mesh.scale.set(w, h, 1);
      p.mesh.position.set(x + w / 2, 0, 0);
      x += w + gap;
    }
  }

  /** A decoded kind-2 binary frame. */
  onFrame(frame) {
    const p = this.panels.get(frame.name);
    if (!p) return;
    if (p.busy) {
      if (p.queued) this.dropped++;
      p.queued = frame.jpeg.slice(); // copy: the socket's buffer is not ours to keep
      return;
    }
    this._decode(p, frame.jpeg);
  }

  _decode(p, bytes) {
    p.busy = true;
    createImageBitmap(new Blob([bytes], { type: "image/jpeg" }), { imageOrientation: "flipY" })
      .then((bitmap) => {
        if (p.bitmap) p.bitmap.close();
        p.bitmap = bitmap;
        p.texture.image = bitmap;
        p.texture.needsUpdate = true;
        p.mesh.material.color.setHex(0xffffff);
        const aspect = bitmap.width / Math.max(1, bitmap.height);
        p.frames++;
        this.decoded++;
        if (!p.mesh.visible || Math.abs(aspect - p.aspect) > 1e-3) {
          p.aspect = aspect;
          p.mesh.visible = true;
          this.layout();
        }
      })
      .catch((err) => this.onError(p.name, err))
      .finally(() => {
        p.busy = false;
        if (p.queued) {
          const next = p.queued;
          p.queued = null;
          this._decode(p, next);
        }
      });
  }
}

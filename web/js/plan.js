// The policy's plan in the scene (`tactar serve --policy`): per arm, the slow policy's newest
// chunk as a path of future TCP positions (a line with a point per action) and the path the
// TCP took since that plan in a second colour. Both are in local-floor, under the same root as
// the TCP spheres (so a calibration drag moves them together).

import * as THREE from "three";

const MAX_EXECUTED = 256;
const PLAN_COLOR = 0x38c6f4;
const EXECUTED_COLOR = 0xffa13d;

class ArmPlan {
  constructor(parent) {
    const planGeo = new THREE.BufferGeometry();
    this.planLine = new THREE.Line(planGeo, new THREE.LineBasicMaterial({ color: PLAN_COLOR }));
    this.planDots = new THREE.Points(planGeo, new THREE.PointsMaterial({ color: PLAN_COLOR, size: 0.006 }));
    this.execPos = new Float32Array(MAX_EXECUTED * 3);
    const execGeo = new THREE.BufferGeometry();
    execGeo.setAttribute("position", new THREE.BufferAttribute(this.execPos, 3));
    execGeo.setDrawRange(0, 0);
    this.execLine = new THREE.Line(execGeo, new THREE.LineBasicMaterial({ color: EXECUTED_COLOR }));
    for (const o of [this.planLine, this.planDots, this.execLine]) {
      o.frustumCulled = false;
      parent.add(o);
    }
    this.planPoints = 0;
    this.executed = 0;
    this.index = -1;
    this.receivedMs = 0;
    this.ageMs = 0;
    this.rateHz = 0;
    this.skipped = 0;
  }

  setPlan(m, nowMs) {
    const pts = new Float32Array(m.points_xr.length * 3);
    m.points_xr.forEach((p, i) => pts.set(p, 3 * i));
    const geo = this.planLine.geometry;
    geo.setAttribute("position", new THREE.BufferAttribute(pts, 3));
    geo.computeBoundingSphere();
    this.planPoints = m.points_xr.length;
    if (m.index !== this.index) {
      this.executed = 0;
      this.execLine.geometry.setDrawRange(0, 0);
    }
    this.index = m.index;
    this.receivedMs = nowMs;
    this.ageMs = m.age_ms;
    this.rateHz = m.rate_hz;
    this.skipped = m.skipped || 0;
  }

  addExecuted(p) {
    if (this.executed >= MAX_EXECUTED) return;
    const k = this.executed;
    if (k > 0) {
      const o = 3 * (k - 1);
      const dx = p[0] - this.execPos[o], dy = p[1] - this.execPos[o + 1], dz = p[2] - this.execPos[o + 2];
      if (dx * dx + dy * dy + dz * dz < 1e-6) return; // under 1 mm from the last point
    }
    this.execPos.set(p, 3 * k);
    this.executed = k + 1;
    const geo = this.execLine.geometry;
    geo.attributes.position.needsUpdate = true;
    geo.setDrawRange(0, this.executed);
  }
}

export class PolicyPlans {
  constructor(parent) {
    this.parent = parent;
    this.arms = new Map();
  }

  _arm(name) {
    let a = this.arms.get(name);
    if (!a) {
      a = new ArmPlan(this.parent);
      this.arms.set(name, a);
    }
    return a;
  }

  onPlan(m, nowMs) {
    this._arm(m.arm).setPlan(m, nowMs);
  }

  /** Once per applied state: the TCPs the policy drives extend their executed paths. */
  onState(arms) {
    for (const name in arms) {
      const a = arms[name];
      if (a.driver === "policy" && this.arms.has(name)) this.arms.get(name).addExecuted(a.T_xr_tcp.position);
    }
  }

  /** The HUD's mode line while a policy is attached, else null. */
  hudText(arms, nowMs) {
    if (this.arms.size === 0) return null;
    const parts = [];
    for (const [name, p] of this.arms) {
      const d = arms && arms[name] ? arms[name].driver : "?";
      const age = (p.ageMs + (nowMs - p.receivedMs)) / 1000;
      parts.push(d === "policy" ? `${name} policy, plan ${age.toFixed(1)} s, ${p.rateHz.toFixed(1)} Hz`
        : d === "teleop" ? `${name} yours (release: policy)` : `${name} hold`);
    }
    return parts.join("; ");
  }

  status() {
    const out = {};
    for (const [name, p] of this.arms) {
      out[name] = { index: p.index, planPoints: p.planPoints, executed: p.executed, rateHz: p.rateHz,
        skipped: p.skipped,
        first: p.planPoints > 0 ? Array.from(p.planLine.geometry.attributes.position.array.slice(0, 3)) : null };
    }
    return out;
  }
}

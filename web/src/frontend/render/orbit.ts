/**
 * Orbit camera with rotate / pan / zoom by mouse, touch and keyboard, and
 * spin (continuous rotation). State is a quaternion, a distance and a
 * target, exactly what the URL's `camera=` carries.
 */
import * as THREE from 'three';
import type { CameraState } from '../../base/url_state';

/** The default view: anterior-left-above three-quarter view, z up. */
export function defaultCamera(): CameraState {
  const m = new THREE.Matrix4().lookAt(
    new THREE.Vector3(-0.55, -1.0, 0.45),
    new THREE.Vector3(0, 0, 0),
    new THREE.Vector3(0, 0, 1),
  );
  const q = new THREE.Quaternion().setFromRotationMatrix(m);
  return { quaternion: [q.x, q.y, q.z, q.w], distance: 2.8, target: [0, 0, 0] };
}

/**
 * The default view of an oriented volume (its world is RAS): anterior, as
 * 3D Slicer opens: the face toward the viewer, superior up, the patient's
 * left on the viewer's right.
 */
export function anteriorCamera(): CameraState {
  const m = new THREE.Matrix4().lookAt(
    new THREE.Vector3(0, 1, 0),
    new THREE.Vector3(0, 0, 0),
    new THREE.Vector3(0, 0, 1),
  );
  const q = new THREE.Quaternion().setFromRotationMatrix(m);
  return { quaternion: [q.x, q.y, q.z, q.w], distance: 2.8, target: [0, 0, 0] };
}

/** The default camera of a dataset: anterior when it is oriented, else the three-quarter view. */
export function cameraFor(oriented: boolean): CameraState {
  return oriented ? anteriorCamera() : defaultCamera();
}

export class Orbit {
  readonly q = new THREE.Quaternion();
  distance = 2;
  readonly target = new THREE.Vector3();
  spin = false;
  /** Radians per second of spin about the world z axis. */
  spinRate = 0.6;

  constructor(state: CameraState) {
    this.set(state);
  }

  set(s: CameraState): void {
    this.q.set(s.quaternion[0], s.quaternion[1], s.quaternion[2], s.quaternion[3]).normalize();
    this.distance = s.distance;
    this.target.set(s.target[0], s.target[1], s.target[2]);
  }

  get(): CameraState {
    return {
      quaternion: [this.q.x, this.q.y, this.q.z, this.q.w],
      distance: this.distance,
      target: [this.target.x, this.target.y, this.target.z],
    };
  }

  apply(camera: THREE.PerspectiveCamera): void {
    const off = new THREE.Vector3(0, 0, this.distance).applyQuaternion(this.q);
    camera.position.copy(this.target).add(off);
    camera.quaternion.copy(this.q);
    camera.updateMatrixWorld();
  }

  /** Trackball-style rotation from a screen drag (pixels, viewport height h). */
  rotate(dx: number, dy: number, h: number): void {
    const k = (Math.PI * 1.2) / Math.max(200, h);
    const yaw = new THREE.Quaternion().setFromAxisAngle(new THREE.Vector3(0, 0, 1), -dx * k);
    const right = new THREE.Vector3(1, 0, 0).applyQuaternion(this.q);
    const pitch = new THREE.Quaternion().setFromAxisAngle(right, -dy * k);
    this.q.premultiply(yaw).premultiply(pitch).normalize();
  }

  pan(dx: number, dy: number, h: number, fovDeg: number): void {
    const world = (2 * this.distance * Math.tan((fovDeg * Math.PI) / 360)) / Math.max(1, h);
    const right = new THREE.Vector3(1, 0, 0).applyQuaternion(this.q);
    const up = new THREE.Vector3(0, 1, 0).applyQuaternion(this.q);
    this.target.addScaledVector(right, -dx * world).addScaledVector(up, dy * world);
    this.target.clampScalar(-1.5, 1.5);
  }

  zoom(factor: number): void {
    this.distance = Math.min(12, Math.max(0.25, this.distance * factor));
  }

  /** Advances spin; true when it moved. */
  tick(dtMs: number): boolean {
    if (!this.spin) return false;
    const yaw = new THREE.Quaternion().setFromAxisAngle(
      new THREE.Vector3(0, 0, 1),
      (this.spinRate * dtMs) / 1000,
    );
    this.q.premultiply(yaw).normalize();
    return true;
  }
}

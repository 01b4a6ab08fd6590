// gaitrig's offline trial viewer: the 3D view of report/index.html.
//
// Bundled with three.js (GLTFLoader, OrbitControls) into ONE classic script
// (dist/viewer.js, by build.mjs), so that the report works opened from disk:
// file:// pages may not load ES modules nor fetch(). The GLB comes from a
// classic script beside it, trial.glb.js:
//     window.GAITRIG_TRIAL_GLB_B64 = "<base64 of trial.glb>";
// Served over http without that script, it fetches trial.glb instead.
//
// The page provides: #view (the canvas goes there), #play, #scrub (a range
// input), #time, #camera (a select), #meshes (a checkbox), #ticks (event
// marks are put there), #status, and any element with data-t="<seconds>"
// (clicking it seeks there). body[data-state] becomes "ready" or "error".
// Everything the trial carries is in scene.extras.gaitrig (format
// gaitrig.trial, see crates/viz/src/glb.rs).
import {
  WebGLRenderer, Scene, PerspectiveCamera, Color, HemisphereLight, DirectionalLight, AnimationMixer,
  LoopRepeat, Vector3,
} from 'three';
import { GLTFLoader } from 'three/examples/jsm/loaders/GLTFLoader.js';
import { OrbitControls } from 'three/examples/jsm/controls/OrbitControls.js';

const BACKGROUND = 0x20242b;

function b64ToArrayBuffer(b64) {
  if (typeof Uint8Array.fromBase64 === 'function') return Uint8Array.fromBase64(b64).buffer;
  const bin = atob(b64);
  const out = new Uint8Array(bin.length);
  for (let i = 0; i < bin.length; i++) out[i] = bin.charCodeAt(i);
  return out.buffer;
}

async function glbBytes() {
  if (typeof window.GAITRIG_TRIAL_GLB_B64 === 'string') return b64ToArrayBuffer(window.GAITRIG_TRIAL_GLB_B64);
  const r = await fetch('trial.glb');
  if (!r.ok) throw new Error('trial.glb: HTTP ' + r.status);
  return r.arrayBuffer();
}

const $ = (id) => document.getElementById(id);

function status(msg, isError) {
  const el = $('status');
  if (el) { el.textContent = msg; el.className = isError ? 'error' : ''; }
}

async function main() {
  const host = $('view');
  let renderer;
  try {
    // preserveDrawingBuffer: the tests read the canvas back.
    renderer = new WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
  } catch (e) {
    status('This browser has no WebGL: ' + e.message, true);
    document.body.dataset.state = 'error';
    return;
  }
  renderer.setPixelRatio(Math.min(window.devicePixelRatio || 1, 2));
  host.appendChild(renderer.domElement);

  const scene = new Scene();
  scene.background = new Color(BACKGROUND);
  scene.add(new HemisphereLight(0xffffff, 0x404040, 2.2));
  const sun = new DirectionalLight(0xffffff, 1.6);
  sun.position.set(3, 5, 2);
  scene.add(sun);

  const gltf = await new Promise((resolve, reject) =>
    glbBytes().then((buf) => new GLTFLoader().parse(buf, '', resolve, reject), reject));
  scene.add(gltf.scene);
  const meta = (gltf.scene.userData || {}).gaitrig || {};
  const fps = meta.fps || 60;

  const byKind = (kind) => {
    const out = [];
    gltf.scene.traverse((o) => { if (o.userData.gaitrig && o.userData.gaitrig.kind === kind) out.push(o); });
    return out;
  };
  const keypoints = byKind('keypoint');
  const meshes = byKind('keyframe_mesh');
  // Shown or not by their animated scale (1/0): hidden ones are not drawn at all.
  const switched = [...meshes, ...byKind('footprint')];
  let meshesOn = true;
  function applyVisibility() {
    for (const o of switched) o.visible = o.scale.x > 0 && (meshesOn || o.userData.gaitrig.kind !== 'keyframe_mesh');
  }

  // The orbit camera looks at the subject from the front left, 45 deg up.
  const orbit = new PerspectiveCamera(40, 1, 0.02, 100);
  const pelvis = gltf.scene.getObjectByName('pelvis');
  const target = pelvis ? pelvis.position.clone().setY(0.8) : new Vector3(0, 0.8, 0);
  orbit.position.set(target.x + 2.6, 1.9, target.z - 2.6);
  const controls = new OrbitControls(orbit, renderer.domElement);
  controls.target.copy(target);
  controls.update();
  let active = orbit;
  // Drawn on demand: while playing, or after something changed.
  let dirty = true;
  controls.addEventListener('change', () => { dirty = true; });

  const mixer = new AnimationMixer(gltf.scene);
  const clip = gltf.animations[0];
  const action = clip ? mixer.clipAction(clip) : null;
  const duration = clip ? clip.duration : 0;
  if (action) { action.setLoop(LoopRepeat, Infinity); action.play(); }
  let playing = false;
  const scrub = $('scrub'), play = $('play'), label = $('time');
  scrub.max = String(duration);
  scrub.step = String(1 / fps);
  const firstFrame = meta.first_frame || 0;
  function setTime(t) {
    if (!action) return;
    action.time = Math.max(0, Math.min(duration, t));
    mixer.update(0);
    applyVisibility();
    dirty = true;
  }
  function showTime() {
    const t = action ? action.time : 0;
    scrub.value = String(t);
    label.textContent = `${t.toFixed(3)} s, frame ${firstFrame + Math.round(t * fps)}`;
  }
  function setPlaying(p) { playing = p; play.textContent = p ? 'Pause' : 'Play'; dirty = true; }
  play.onclick = () => setPlaying(!playing);
  scrub.oninput = () => { setPlaying(false); setTime(parseFloat(scrub.value)); };
  setTime(0);

  // Event marks over the timeline, and anything with data-t seeks.
  const ticks = $('ticks');
  if (ticks && duration > 0) {
    for (const ev of meta.events || []) {
      const m = document.createElement('span');
      m.className = 'tick ' + ev.side;
      m.style.left = `${(100 * ev.t_s) / duration}%`;
      m.title = `${ev.marker} at ${ev.t_s.toFixed(3)} s`;
      m.textContent = ev.event;
      m.dataset.t = String(ev.t_s);
      ticks.appendChild(m);
    }
  }
  document.querySelectorAll('[data-t]').forEach((el) => {
    el.addEventListener('click', () => { setPlaying(false); setTime(parseFloat(el.dataset.t)); });
  });

  const meshBox = $('meshes');
  if (meshBox) {
    meshBox.disabled = meshes.length === 0;
    meshBox.onchange = () => { meshesOn = meshBox.checked; applyVisibility(); dirty = true; };
  }

  const camSel = $('camera');
  const cams = gltf.cameras || [];
  cams.forEach((c, i) => {
    const o = document.createElement('option');
    o.value = String(i);
    o.textContent = c.name || `camera ${i}`;
    camSel.appendChild(o);
  });
  camSel.onchange = () => { active = camSel.value === 'orbit' ? orbit : cams[+camSel.value]; resize(); };

  function resize() {
    const w = host.clientWidth || 800, h = host.clientHeight || 500;
    renderer.setSize(w, h);
    for (const c of [orbit, ...cams]) { c.aspect = w / h; c.updateProjectionMatrix(); }
    dirty = true;
  }
  window.addEventListener('resize', resize);
  resize();

  let last = performance.now();
  let frames = 0;
  function tick(now) {
    // Real time, but no jump after the page was in the background.
    const dt = Math.min((now - last) / 1000, 0.5);
    last = now;
    if (playing && action) { mixer.update(dt); applyVisibility(); dirty = true; }
    if (dirty) {
      dirty = false;
      showTime();
      renderer.render(scene, active);
      frames++;
    }
    requestAnimationFrame(tick);
  }
  requestAnimationFrame(tick);

  // For tests and the curious.
  window.gaitrigViewer = {
    meta, duration, fps, scene: gltf.scene,
    keypoints: keypoints.map((k) => k.name), meshes: meshes.length, cameras: cams.length,
    getTime: () => (action ? action.time : 0), setTime, isPlaying: () => playing,
    renderedFrames: () => frames,
    // A keypoint's position at the current time, in the floor frame (z up).
    keypointFloor: (name) => {
      const o = gltf.scene.getObjectByName(name);
      if (!o) return null;
      gltf.scene.updateMatrixWorld(true);
      const p = new Vector3();
      o.getWorldPosition(p);
      return [p.x, -p.z, p.y];
    },
  };
  status(`${keypoints.length} keypoints, ${meshes.length} meshes, ${cams.length} cameras, ` +
    `${(meta.events || []).length} events, ${duration.toFixed(2)} s at ${fps.toFixed(2)} fps; ` +
    'left foot blue, right foot red');
  document.body.dataset.state = 'ready';
}

main().catch((e) => {
  console.error(e);
  status('cannot show the trial: ' + (e && e.message ? e.message : e), true);
  document.body.dataset.state = 'error';
});

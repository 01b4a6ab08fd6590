// gaitui's page: one WebSocket (/api/live) brings the page model as JSON
// text messages and each camera's newest JPEG as binary messages (a 28-byte
// header, then the JPEG); actions are JSON POSTs carrying the session's
// CSRF token. Plain JavaScript, no libraries, nothing from the internet.
'use strict';

const S = {
  auth: false, csrf: null, exposure: 'loopback', tokenConfigured: false,
  model: null, lastAction: null, ws: null, backoff: 500, tiles: [], ids: [], lastFrameAt: [], overlaysOn: false,
};
const $ = (id) => document.getElementById(id);

function fmtBytes(b) {
  if (b == null) return '—';
  const u = ['B', 'kB', 'MB', 'GB', 'TB'];
  let i = 0; let v = b;
  while (v >= 1000 && i < u.length - 1) { v /= 1000; i++; }
  return (i === 0 ? v.toFixed(0) : v.toFixed(v < 10 ? 2 : 1)) + ' ' + u[i];
}
function fmtDuration(s) {
  if (s == null || !isFinite(s)) return '—';
  s = Math.max(0, Math.floor(s));
  const h = Math.floor(s / 3600); const m = Math.floor((s % 3600) / 60); const sec = s % 60;
  const two = (n) => String(n).padStart(2, '0');
  return h > 0 ? `${h}:${two(m)}:${two(sec)}` : `${m}:${two(sec)}`;
}
function fmtAge(s) {
  if (s == null) return '';
  if (s < 90) return `${Math.round(s)} s`;
  if (s < 5400) return `${Math.round(s / 60)} min`;
  if (s < 172800) return `${Math.round(s / 3600)} h`;
  return `${Math.round(s / 86400)} days`;
}

function say(text, ok) {
  const m = $('message');
  m.textContent = text || '';
  m.dataset.ok = ok === false ? 'false' : 'true';
}

async function getSession() {
  try {
    const r = await fetch('/api/session', { credentials: 'same-origin', cache: 'no-store' });
    const j = await r.json();
    S.auth = !!j.authenticated; S.csrf = j.csrf || null; S.exposure = j.exposure; S.tokenConfigured = !!j.token_configured;
  } catch (e) { /* the feed's state says it */ }
  renderAuth();
}

async function login(token) {
  const r = await fetch('/api/login', {
    method: 'POST', credentials: 'same-origin',
    headers: { 'Content-Type': 'application/json' }, body: JSON.stringify({ token }),
  });
  const j = await r.json().catch(() => ({}));
  if (!r.ok) { say(j.error || `login refused (${r.status})`, false); return false; }
  S.csrf = j.csrf; S.auth = true;
  say('logged in', true);
  renderAuth();
  if (!S.ws) connect();
  return true;
}

async function post(path, body) {
  const r = await fetch(path, {
    method: 'POST', credentials: 'same-origin',
    headers: { 'Content-Type': 'application/json', 'X-Gaitui-Csrf': S.csrf || '' },
    body: JSON.stringify(body || {}),
  });
  const j = await r.json().catch(() => ({}));
  if (r.status === 401) { S.auth = false; renderAuth(); }
  if (!r.ok) { say(j.error || `refused (${r.status})`, false); return null; }
  say(j.message || 'done', true);
  return j;
}

function renderAuth() {
  const needLogin = !S.auth && S.tokenConfigured;
  $('login').hidden = !needLogin;
  $('logout').hidden = !S.auth || S.csrf == null;
  if (!S.tokenConfigured && !S.auth) say('view only: this screen has no token file', true);
  renderButtons();
}

function renderButtons() {
  const m = S.model;
  const up = !!m && m.daemon.state === 'up';
  const can = S.auth && up;
  const recording = !!(m && m.recording);
  $('start').disabled = !(can && !m.capturing);
  $('record').disabled = !(can && !recording);
  $('stop').disabled = !(can && m.capturing);
  $('align').disabled = !(can && m.capturing && !(m.align && m.align.state === 'running'));
  const ov = $('overlays');
  ov.disabled = !m || !m.overlays_allowed;
  if (ov.disabled) ov.checked = false;
  S.overlaysOn = ov.checked;
}

function makeTiles(ids) {
  const grid = $('grid');
  grid.textContent = '';
  S.tiles = []; S.ids = ids.slice(); S.lastFrameAt = ids.map(() => 0);
  const tpl = $('tile-template');
  ids.forEach((id, i) => {
    const el = tpl.content.firstElementChild.cloneNode(true);
    el.dataset.camera = id; el.dataset.index = String(i);
    el.querySelector('.name').textContent = id;
    grid.appendChild(el);
    S.tiles.push({
      el, img: el.querySelector('img'), canvas: el.querySelector('canvas'), url: null, frames: 0,
      name: el.querySelector('.name'), state: el.querySelector('.state'), fps: el.querySelector('.fps'),
      lost: el.querySelector('.lost'), dropped: el.querySelector('.dropped'), phase: el.querySelector('.phase'),
      exposure: el.querySelector('.exposure'), gain: el.querySelector('.gain'),
      calibration: el.querySelector('.calibration'), reason: el.querySelector('.reason'), overlay: null,
    });
  });
}

function render(m) {
  S.model = m;
  if (!m) return;
  const ids = m.cameras.map((c) => c.id);
  if (ids.join('\n') !== S.ids.join('\n')) makeTiles(ids);
  $('rig').textContent = m.rig ? `${m.rig}${m.source ? ' (' + m.source + ')' : ''}` : '—';
  const d = $('daemon');
  d.dataset.state = m.daemon.state;
  d.textContent = {
    up: 'gaitd running', restarting: 'gaitd restarting…', not_running: 'gaitd not running',
    no_access: 'gaitd refuses this screen', unresponsive: 'gaitd not answering', unknown: 'asking gaitd…',
  }[m.daemon.state] || m.daemon.state;
  d.title = m.daemon.message;
  const c = $('capture');
  const recording = !!m.recording;
  c.dataset.state = recording ? 'recording' : (m.capturing ? 'capturing' : 'stopped');
  c.textContent = recording ? 'recording' : (m.capturing ? `capturing ${fmtDuration(m.capturing_for_s)}` : 'stopped');

  $('recording').hidden = !recording;
  if (recording) {
    const r = m.recording;
    $('rec-name').textContent = r.name; $('rec-name').title = r.file;
    $('rec-state').textContent = r.state + (r.error ? ': ' + r.error : '');
    $('rec-elapsed').textContent = fmtDuration(r.elapsed_s);
    $('rec-size').textContent = fmtBytes(r.bytes) + (r.rate_bytes_s ? ` (${fmtBytes(r.rate_bytes_s)}/s)` : '');
    $('rec-frames').textContent = String(r.frames_written) + (r.frames_dropped ? ` (${r.frames_dropped} dropped)` : '');
    $('rec-free').textContent = fmtBytes(r.free_bytes);
    $('rec-left').textContent = r.time_left_s != null ? fmtDuration(r.time_left_s) : '—';
  }

  const a = m.align || { state: 'idle' };
  $('align-state').textContent = a.state === 'running'
    ? `aligning phases: ${a.restarts} restarts, ${a.elapsed_s.toFixed(0)} s`
    : (a.state === 'done' ? `phase alignment: ${a.message}` : '');
  const sync = [];
  if (m.completeness != null) sync.push(`framesets ${(m.completeness * 100).toFixed(1)} % complete`);
  (m.sync_warnings || []).forEach((w) => sync.push(w));
  $('sync').textContent = sync.join(' · ');
  $('problems').textContent = (m.problems || []).join(' · ');
  const act = m.action ? JSON.stringify(m.action) : null;
  if (act && act !== S.lastAction) say(`${m.action.what}: ${m.action.message}`, m.action.ok);
  S.lastAction = act;

  m.cameras.forEach((cam, i) => {
    const t = S.tiles[i];
    if (!t) return;
    t.el.dataset.health = cam.health.colour;
    t.el.dataset.state = cam.state || 'unknown';
    t.state.textContent = cam.state || '';
    t.fps.textContent = `${cam.fps.toFixed(1)} / ${cam.target_fps != null ? cam.target_fps : '?'}`;
    t.lost.textContent = String(cam.lost);
    t.dropped.textContent = String(cam.dropped);
    t.phase.textContent = cam.phase_ms != null ? `${cam.phase_ms >= 0 ? '+' : ''}${cam.phase_ms.toFixed(2)} ms` : '—';
    t.exposure.textContent = cam.exposure;
    t.gain.textContent = cam.gain;
    const cal = cam.calibration;
    t.calibration.textContent = cal.text;
    t.calibration.dataset.state = cal.state;
    t.reason.textContent = cam.health.reason;
    t.overlay = cam.overlay || null;
    drawOverlay(t);
  });
  renderButtons();
}

function drawOverlay(t) {
  const cv = t.canvas;
  const ctx = cv.getContext('2d');
  const o = S.overlaysOn && S.model && S.model.overlays_allowed ? t.overlay : null;
  t.el.dataset.overlay = o ? o.shape.kind : 'none';
  if (!o) { ctx.clearRect(0, 0, cv.width, cv.height); return; }
  // The canvas covers the view; draw in image pixels, letterboxed like the image.
  const r = cv.getBoundingClientRect();
  cv.width = Math.max(1, Math.round(r.width)); cv.height = Math.max(1, Math.round(r.height));
  const s = Math.min(cv.width / o.width, cv.height / o.height);
  const ox = (cv.width - o.width * s) / 2; const oy = (cv.height - o.height * s) / 2;
  const X = (x) => ox + x * s; const Y = (y) => oy + y * s;
  ctx.clearRect(0, 0, cv.width, cv.height);
  ctx.lineWidth = 2;
  if (o.shape.kind === 'board') {
    ctx.strokeStyle = o.shape.found ? '#2fa35a' : '#e0443a';
    ctx.fillStyle = ctx.strokeStyle;
    const c = o.shape.corners;
    ctx.beginPath();
    c.forEach((p, i) => { if (i === 0) ctx.moveTo(X(p[0]), Y(p[1])); else ctx.lineTo(X(p[0]), Y(p[1])); });
    ctx.stroke();
    c.forEach((p) => { ctx.beginPath(); ctx.arc(X(p[0]), Y(p[1]), 3, 0, 2 * Math.PI); ctx.fill(); });
  } else if (o.shape.kind === 'keypoints') {
    const pts = o.shape.points;
    ctx.strokeStyle = '#4c8dff';
    o.shape.bones.forEach((b) => {
      const p = pts[b[0]]; const q = pts[b[1]];
      if (!p || !q || p.score <= 0 || q.score <= 0) return;
      ctx.beginPath(); ctx.moveTo(X(p.x), Y(p.y)); ctx.lineTo(X(q.x), Y(q.y)); ctx.stroke();
    });
    ctx.fillStyle = '#ffd36b';
    pts.forEach((p) => { if (p.score > 0) { ctx.beginPath(); ctx.arc(X(p.x), Y(p.y), 3, 0, 2 * Math.PI); ctx.fill(); } });
  }
}

function frame(buf) {
  if (buf.byteLength < 28) return;
  const dv = new DataView(buf);
  if (dv.getUint8(0) !== 70 || dv.getUint8(1) !== 1) return;
  const i = dv.getUint16(2, true);
  const t = S.tiles[i];
  if (!t) return;
  const seq = dv.getBigUint64(4, true);
  const url = URL.createObjectURL(new Blob([new Uint8Array(buf, 28)], { type: 'image/jpeg' }));
  const old = t.url;
  t.url = url;
  t.img.onload = () => { if (old) URL.revokeObjectURL(old); };
  t.img.onerror = () => { if (old) URL.revokeObjectURL(old); };
  t.img.src = url;
  t.frames += 1;
  t.el.dataset.seq = seq.toString();
  t.el.dataset.frames = String(t.frames);
  t.el.dataset.live = 'true';
  S.lastFrameAt[i] = performance.now();
}

function connect() {
  const proto = location.protocol === 'https:' ? 'wss://' : 'ws://';
  let ws;
  try { ws = new WebSocket(proto + location.host + '/api/live'); } catch (e) { retry(); return; }
  ws.binaryType = 'arraybuffer';
  S.ws = ws;
  ws.onopen = () => { S.backoff = 500; $('feed').dataset.state = 'open'; $('feed').textContent = 'live feed: open'; };
  ws.onmessage = (ev) => {
    if (typeof ev.data === 'string') {
      try { const j = JSON.parse(ev.data); if (j.type === 'model') render(j.model); } catch (e) { /* ignore */ }
    } else {
      frame(ev.data);
    }
  };
  ws.onclose = () => { S.ws = null; retry(); };
  ws.onerror = () => { try { ws.close(); } catch (e) { /* closing */ } };
}

function retry() {
  $('feed').dataset.state = 'reconnecting';
  $('feed').textContent = 'live feed: reconnecting…';
  const wait = S.backoff;
  S.backoff = Math.min(S.backoff * 2, 5000);
  setTimeout(async () => { await getSession(); if (S.exposure === 'network' && !S.auth) { retry(); return; } connect(); }, wait);
}

// A preview older than 3 s is shown dimmed.
setInterval(() => {
  const now = performance.now();
  S.tiles.forEach((t, i) => {
    if (t.frames > 0) t.el.dataset.live = now - S.lastFrameAt[i] > 3000 ? 'stale' : 'true';
  });
}, 1000);

window.addEventListener('DOMContentLoaded', async () => {
  $('login').addEventListener('submit', async (ev) => {
    ev.preventDefault();
    const v = $('token').value;
    $('token').value = '';
    await login(v);
  });
  $('logout').addEventListener('click', async () => {
    await post('/api/logout', {});
    S.auth = false; S.csrf = null; renderAuth();
  });
  $('start').addEventListener('click', () => post('/api/start', { record: false }));
  $('record').addEventListener('click', () => {
    const name = $('record-name').value.trim();
    const body = { record: true };
    if (name) body.name = name;
    post('/api/start', body);
  });
  $('stop').addEventListener('click', () => post('/api/stop', {}));
  $('align').addEventListener('click', () => post('/api/align-phase', {}));
  $('overlays').addEventListener('change', () => { S.overlaysOn = $('overlays').checked; S.tiles.forEach(drawOverlay); });
  // A login link (gaitui url) carries the token after '#': it never reaches a server log.
  const m = /^#token=([^&]+)/.exec(location.hash);
  if (m) {
    history.replaceState(null, '', location.pathname);
    await getSession();
    await login(decodeURIComponent(m[1]));
  } else {
    await getSession();
  }
  if (S.exposure === 'network' && !S.auth) { $('feed').textContent = 'live feed: log in first'; return; }
  connect();
});

// The mpeg4face browser viewer: joins a room of an mpeg4face room server and shows every
// participant as a glTF head (exported by the server from the participant's FDP), animated
// live by the decoded FAP frames the server sends (net/watch.py has the protocol).
//
// The page applies a frame's 66 low-level FAP values (FAP units) to the head through the
// file's own description in mesh.extras.mpeg4face: each morph target's FAP and kind
// (linear: weight = value / scale; interval: 0..1 across [lo, hi]), and each joint's
// rotations (FAP, axis, radians per FAP unit, composed in FAP order) and translations
// (model units per FAP unit, added to its rest translation).
//
// URL: /ROOM (everyone) or /ROOM/NAME (one participant); #token=SECRET for a server with a
// token. Query: view=front|left|right|three-quarter, background=RRGGBB, hud=0, aa=0|1
// (multisampling; default: on a GPU only), and for tests hold=N (stop at the first frame
// numbered N or later).
import * as THREE from 'three';
import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';

const FAP_COUNT = 68;
const FOV_Y_DEG = 20;          // as the project's renderer (render/camera.py)
const VIEWS = { front: 0, left: Math.PI / 2, right: -Math.PI / 2, 'three-quarter': 35 * Math.PI / 180 };

const query = new URLSearchParams(location.search);
const fragment = new URLSearchParams(location.hash.slice(1));
const token = fragment.get('token');
const path = location.pathname.split('/').filter(Boolean);
const room = path[0];
const only = path[1] || null;
const hold = query.has('hold') ? Number(query.get('hold')) : null;
const yaw = VIEWS[query.get('view') || 'front'] ?? 0;
const background = new THREE.Color('#' + (/^[0-9a-fA-F]{6}$/.test(query.get('background') || '') ? query.get('background') : '202226'));

const canvas = document.getElementById('view');
const hud = document.getElementById('hud');
if (query.get('hud') === '0') hud.classList.add('hidden');
document.getElementById('room').textContent = room + (only ? ' / ' + only : '');
const statusLine = document.getElementById('status');
const peopleList = document.getElementById('people');

// Multisampling doubles a frame's cost with software WebGL (SwiftShader, llvmpipe), where
// it would halve the frame rate: on by default only on a GPU (aa=1 / aa=0 to choose).
function softwareWebGL() {
	try {
		const gl = document.createElement('canvas').getContext('webgl2');
		const info = gl.getExtension('WEBGL_debug_renderer_info');
		const name = String(gl.getParameter(info ? info.UNMASKED_RENDERER_WEBGL : gl.RENDERER));
		const lose = gl.getExtension('WEBGL_lose_context');
		if (lose) lose.loseContext();
		return /swiftshader|llvmpipe|softpipe|software/i.test(name);
	} catch (e) {
		return false;
	}
}
const antialias = query.has('aa') ? query.get('aa') !== '0' : !softwareWebGL();
const renderer = new THREE.WebGLRenderer({ canvas, antialias });
renderer.setPixelRatio(window.devicePixelRatio);
renderer.setScissorTest(true);
const loader = new GLTFLoader();

const faces = new Map();          // slot -> Face
const stats = { fps: 0, renders: 0, frames: 0, bytes: 0, connects: 0 };

// Lighting per vertex (a hemisphere and a key light from above the camera's right, in
// view space), the albedo (vertex colours or the atlas) per pixel: with software WebGL the
// fragment work of a physically based material costs half the frame rate, and a face
// shows no difference worth it at these sizes.
const VERTEX_SHADER = `
#include <common>
#include <skinning_pars_vertex>
uniform vec3 keyDirection;
uniform vec3 keyColor;
uniform vec3 skyColor;
uniform vec3 groundColor;
varying vec3 vLight;
varying vec2 vUv;
#ifdef USE_COLOR
varying vec3 vColor;
#endif
void main() {
	#include <beginnormal_vertex>
	#include <skinbase_vertex>
	#include <skinnormal_vertex>
	#include <defaultnormal_vertex>
	#include <begin_vertex>
	#include <skinning_vertex>
	#include <project_vertex>
	vec3 n = normalize(transformedNormal);
	vLight = mix(groundColor, skyColor, 0.5 + 0.5 * n.y) + keyColor * max(dot(n, keyDirection), 0.0);
	vUv = uv;
#ifdef USE_COLOR
	vColor = color;
#endif
}`;
const FRAGMENT_SHADER = `
uniform sampler2D atlas;
varying vec3 vLight;
varying vec2 vUv;
#ifdef USE_COLOR
varying vec3 vColor;
#endif
void main() {
	vec3 albedo = vec3(1.0);
#ifdef USE_COLOR
	albedo *= vColor;
#endif
#ifdef USE_ATLAS
	albedo *= texture2D(atlas, vUv).rgb;
#endif
	gl_FragColor = vec4(albedo * vLight, 1.0);
	#include <colorspace_fragment>
}`;

function faceMaterial(gltfMaterial) {
	const map = gltfMaterial.map || null;
	return new THREE.ShaderMaterial({
		vertexShader: VERTEX_SHADER,
		fragmentShader: FRAGMENT_SHADER,
		vertexColors: !!gltfMaterial.vertexColors,
		defines: map ? { USE_ATLAS: '' } : {},
		uniforms: {
			atlas: { value: map },
			keyDirection: { value: new THREE.Vector3(0.35, 0.45, 1.0).normalize() },
			keyColor: { value: new THREE.Color(0.72, 0.7, 0.67) },
			skyColor: { value: new THREE.Color(0.62, 0.62, 0.64) },
			groundColor: { value: new THREE.Color(0.4, 0.37, 0.35) },
		},
		side: THREE.FrontSide,      // every part is a closed or outward-facing surface, as the project draws it
	});
}

class Face {
	constructor(name, slot) {
		this.name = name;
		this.slot = slot;
		this.url = null;
		this.mesh = null;
		this.values = new Float32Array(FAP_COUNT);
		this.frame = null;
		this.dirty = false;
		this.held = false;
		this.scene = new THREE.Scene();
		this.camera = new THREE.PerspectiveCamera(FOV_Y_DEG, 1, 0.1, 100);
		this.model = null;
	}

	async load(url) {
		this.url = url;
		const gltf = await loader.loadAsync(url + (token ? '?token=' + encodeURIComponent(token) : ''));
		if (this.url !== url) return;                  // a newer head was announced meanwhile
		const json = gltf.parser.json;
		const spec = json.meshes[0].extras.mpeg4face;
		let mesh = null;
		gltf.scene.traverse((o) => { if (o.isSkinnedMesh && !mesh) mesh = o; });
		mesh.frustumCulled = false;
		mesh.material = faceMaterial(mesh.material);
		this.takeMorphs(mesh.geometry);
		const bones = {};
		for (const b of mesh.skeleton.bones) bones[b.name] = b;
		const position = json.accessors[json.meshes[0].primitives[0].attributes.POSITION];
		if (this.model) this.scene.remove(this.model);
		this.model = gltf.scene;
		this.scene.add(gltf.scene);
		this.mesh = mesh;
		this.spec = spec;
		this.loadedUrl = url;
		this.bones = bones;
		this.box = [position.min, position.max];
		this.dirty = true;
	}

	// The morph targets are applied here, not in the vertex shader: a frame moves a few of
	// the ~250 targets, each over a few hundred vertices, which is far less work than the
	// shader's loop over every target for every vertex (with software WebGL, 4x the frame
	// rate); skinning stays on the GPU.
	takeMorphs(geometry) {
		const position = geometry.attributes.position;
		this.base = Float32Array.from(position.array);
		this.sparse = (geometry.morphAttributes.position || []).map((attr) => {
			const a = attr.array;
			const moved = [];
			for (let i = 0; i < a.length; i += 3) if (a[i] !== 0 || a[i + 1] !== 0 || a[i + 2] !== 0) moved.push(i);
			const index = Uint32Array.from(moved);
			const delta = new Float32Array(index.length * 3);
			index.forEach((i, k) => { delta[3 * k] = a[i]; delta[3 * k + 1] = a[i + 1]; delta[3 * k + 2] = a[i + 2]; });
			return { index, delta };
		});
		geometry.morphAttributes = {};
		position.setUsage(THREE.DynamicDrawUsage);
		this.position = position;
		this.weights = new Float32Array(this.sparse.length);
	}

	morph() {
		const out = this.position.array;
		out.set(this.base);
		for (let k = 0; k < this.sparse.length; k++) {
			const w = this.weights[k];
			if (w === 0) continue;
			const { index, delta } = this.sparse[k];
			for (let j = 0; j < index.length; j++) {
				const i = index[j];
				out[i] += w * delta[3 * j];
				out[i + 1] += w * delta[3 * j + 1];
				out[i + 2] += w * delta[3 * j + 2];
			}
		}
		this.position.needsUpdate = true;
	}

	// weights and joints for this.values (clamped FAP units)
	apply() {
		const v = this.values;
		const influences = this.weights;
		const targets = this.spec.targets;
		for (let k = 0; k < targets.length; k++) {
			const t = targets[k];
			let w = 0;
			if (t.kind === 'linear') {
				w = v[t.fap - 1] / t.scale;
			} else if (t.kind === 'interval') {
				const f = Math.min(Math.max(v[t.fap - 1], t.lo), t.hi);
				w = t.lo >= 0 ? (f - t.lo) / (t.hi - t.lo) : (t.hi - f) / (t.hi - t.lo);
			}
			influences[k] = w;
		}
		this.morph();
		const q = new THREE.Quaternion();
		const axis = new THREE.Vector3();
		for (const [name, j] of Object.entries(this.spec.joints)) {
			const bone = this.bones[name];
			if (!bone) continue;
			bone.quaternion.identity();
			for (const [fap, ax, ay, az, rate] of (j.rotations || [])) {
				if (v[fap - 1]) bone.quaternion.multiply(q.setFromAxisAngle(axis.set(ax, ay, az).normalize(), rate * v[fap - 1]));
			}
			bone.position.fromArray(j.rest);
			for (const [fap, dx, dy, dz] of (j.translations || [])) {
				bone.position.x += v[fap - 1] * dx;
				bone.position.y += v[fap - 1] * dy;
				bone.position.z += v[fap - 1] * dz;
			}
		}
		this.dirty = false;
	}

	// the camera of render/camera.py's frame_head for the rest pose's bounding box
	frameCamera(aspect) {
		const [lo, hi] = this.box;
		const centre = new THREE.Vector3((lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, (lo[2] + hi[2]) / 2);
		const radius = Math.hypot(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]) / 2;
		const distance = radius * 1.08 / Math.sin(THREE.MathUtils.degToRad(FOV_Y_DEG) / 2) * 0.78;
		const c = this.camera;
		c.aspect = aspect;
		c.near = Math.max(distance * 0.05, 1e-3);
		c.far = distance * 4;
		c.position.set(centre.x + distance * Math.sin(yaw), centre.y, centre.z + distance * Math.cos(yaw));
		c.up.set(0, 1, 0);
		c.lookAt(centre);
		c.updateProjectionMatrix();
		c.updateMatrixWorld();
	}
}

// ------------------------------------------------------------------ the connection
function connect() {
	const ws = new WebSocket((location.protocol === 'https:' ? 'wss://' : 'ws://') + location.host + '/.watch/' + room + (only ? '/' + only : ''));
	ws.binaryType = 'arraybuffer';
	let fatal = false;
	ws.onopen = () => {
		stats.connects += 1;
		ws.send(JSON.stringify({ token, version: 1 }));
		statusLine.textContent = 'connected';
	};
	ws.onmessage = (event) => {
		if (typeof event.data === 'string') {
			const m = JSON.parse(event.data);
			if (m.type === 'participant') {
				let face = faces.get(m.slot);
				if (face && face.name !== m.name) { faces.delete(m.slot); face = null; }
				if (!face) { face = new Face(m.name, m.slot); faces.set(m.slot, face); }
				face.personalised = m.personalised;
				if (face.url !== m.glb) face.load(m.glb).catch((e) => { statusLine.textContent = 'cannot load ' + m.name + ': ' + e; });
			} else if (m.type === 'left') {
				faces.delete(m.slot);
			} else if (m.type === 'error') {
				statusLine.textContent = m.error;
				fatal = m.fatal && !m.retry;
			}
			showPeople();
			return;
		}
		stats.bytes += event.data.byteLength;
		onFrame(new DataView(event.data));
	};
	ws.onclose = () => {
		statusLine.textContent = fatal ? statusLine.textContent : 'reconnecting…';
		if (!fatal) setTimeout(connect, 1000);
	};
}

function onFrame(dv) {
	if (dv.byteLength < 15 || dv.getUint8(0) !== 1) return;
	const face = faces.get(dv.getUint8(1));
	if (!face || face.held) return;
	const frame = dv.getUint32(2, true);
	const v = face.values;
	let offset = 15;
	for (let i = 0; i < FAP_COUNT; i++) {
		if ((dv.getUint8(6 + (i >> 3)) >> (i & 7)) & 1) {
			if (offset + 4 > dv.byteLength) return;
			v[i] = dv.getFloat32(offset, true);
			offset += 4;
		} else {
			v[i] = 0;
		}
	}
	face.frame = frame;
	face.dirty = true;
	stats.frames += 1;
	if (hold !== null && frame >= hold) face.held = true;
}

function showPeople() {
	peopleList.replaceChildren(...[...faces.values()].map((f) => {
		const li = document.createElement('li');
		li.textContent = f.name + (f.mesh ? '' : ' (loading)') + (f.frame !== null ? ' · frame ' + f.frame : '');
		return li;
	}));
}

// ------------------------------------------------------------------ drawing
function shown() {
	return [...faces.values()].filter((f) => f.mesh).sort((a, b) => a.name.localeCompare(b.name));
}

function layout(count, width, height) {
	const cols = Math.max(1, Math.ceil(Math.sqrt(count * width / Math.max(1, height))));
	const rows = Math.max(1, Math.ceil(count / cols));
	const w = Math.floor(width / Math.min(cols, Math.max(1, count)));
	const h = Math.floor(height / rows);
	return (k) => [(k % cols) * w, height - (Math.floor(k / cols) + 1) * h, w, h];      // GL: y from the bottom
}

let lastSecond = performance.now();
let rendersThisSecond = 0;
let lastPeople = 0;

function draw(now) {
	requestAnimationFrame(draw);
	render();
	stats.renders += 1;
	rendersThisSecond += 1;
	if (now - lastSecond >= 1000) {
		stats.fps = rendersThisSecond * 1000 / (now - lastSecond);
		rendersThisSecond = 0;
		lastSecond = now;
	}
	if (now - lastPeople > 500) { showPeople(); lastPeople = now; }
}

function render() {
	const width = canvas.clientWidth;
	const height = canvas.clientHeight;
	if (canvas.width !== Math.floor(width * renderer.getPixelRatio()) || canvas.height !== Math.floor(height * renderer.getPixelRatio())) {
		renderer.setSize(width, height, false);
	}
	const list = shown();
	renderer.setScissor(0, 0, width, height);
	renderer.setViewport(0, 0, width, height);
	renderer.setClearColor(background, 1);
	renderer.clear();
	const rect = layout(list.length, width, height);
	list.forEach((face, k) => {
		const [x, y, w, h] = rect(k);
		if (face.dirty) face.apply();
		face.frameCamera(w / h);
		face.viewport = [x, height - y - h, w, h];                                  // CSS pixels, y down
		renderer.setViewport(x, y, w, h);
		renderer.setScissor(x, y, w, h);
		renderer.render(face.scene, face.camera);
	});
}

// timeFrames(n): milliseconds per frame of n frames drawn back to back, each one waited
// for (a pixel read back), every face's pose applied again each time: what a frame
// costs, apart from the display's 60 Hz and the page's compositing
function timeFrames(n) {
	const gl = renderer.getContext();
	const pixel = new Uint8Array(4);
	gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, pixel);
	const t0 = performance.now();
	for (let i = 0; i < n; i++) {
		for (const f of faces.values()) f.dirty = !!f.mesh;
		render();
		gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, pixel);
	}
	return (performance.now() - t0) / n;
}

// ------------------------------------------------------------------ for tests and tools
// featurePoints(name): each feature point's pixel position (CSS pixels of the page, y down)
// in the pose shown, from the head's skinned and morphed vertices
function featurePoints(name) {
	const face = [...faces.values()].find((f) => f.name === name && f.mesh);
	if (!face || !face.viewport) return null;
	const mesh = face.mesh;
	face.scene.updateMatrixWorld(true);
	mesh.skeleton.update();
	const fps = face.spec.featurePoints;
	const [x0, y0, w, h] = face.viewport;
	const out = {};
	const p = new THREE.Vector3();
	const s = new THREE.Vector3();
	for (const [label, fp] of Object.entries(fps)) {
		if (!fp.vertices || !fp.vertices.length) continue;
		s.set(0, 0, 0);
		fp.vertices.forEach((vi, k) => { mesh.getVertexPosition(vi, p); s.addScaledVector(p, fp.weights[k]); });
		s.add(new THREE.Vector3().fromArray(fp.offset || [0, 0, 0]));
		mesh.localToWorld(s);
		s.project(face.camera);
		out[label] = [x0 + (s.x + 1) / 2 * w, y0 + (1 - s.y) / 2 * h];
	}
	return out;
}

window.mpeg4face = {
	stats,
	faces: () => [...faces.values()].map((f) => ({ name: f.name, slot: f.slot, loaded: !!f.mesh, frame: f.frame, held: f.held,
		personalised: !!f.personalised && f.loadedUrl === f.url, values: Array.from(f.values), viewport: f.viewport || null })),
	featurePoints,
	timeFrames,
};

connect();
requestAnimationFrame(draw);

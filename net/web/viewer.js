// The mpeg4face browser viewer: joins a room of an mpeg4face room server and shows every
// participant as a glTF head (exported by the server from the participant's FDP), animated
// live by the decoded FAP frames the server sends (net/watch.py has the protocol).
//
// The page applies a frame's 66 low-level FAP values (FAP units) to the head through the
// file's own description in mesh.extras.mpeg4face: each morph target's FAP and kind
// (linear: weight = value / scale; interval: 0..1 across [lo, hi]), and each joint's
// rotations (FAP, axis, radians per FAP unit, composed in FAP order) and translations
// (model units per FAP unit, added to its rest translation). The page reads the morph
// targets from the file itself, as the sparse lists they are, and applies them on the CPU
// to every primitive: the head and its hair, brow and lash cards, which are drawn
// alpha-masked, the brows' and lashes' soft fringe blended over them.
//
// window.mpeg4face (for tests and tools): stats (the connection's times on the page's
// clock), faces() (each face's state and times: introduced, first drawn, first drawn as
// its own head), featurePoints(name), timeFrames(n), programs().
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
// drawn in the file's order, the fringes last (no depth sorting: it would bound every
// skinned part on the CPU once, a good part of a head's first draw)
renderer.sortObjects = false;
const loader = new GLTFLoader();

const faces = new Map();          // slot -> Face
// connectedAt, welcomedAt: the page's clock (performance.now(), ms) at the last connection's
// open and its welcome
const stats = { fps: 0, renders: 0, frames: 0, bytes: 0, connects: 0, connectedAt: null, welcomedAt: null };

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
varying vec3 vLightBack;
varying vec2 vUv;
#ifdef USE_COLOR
varying vec3 vColor;
#endif
vec3 light(vec3 n) {
	return mix(groundColor, skyColor, 0.5 + 0.5 * n.y) + keyColor * max(dot(n, keyDirection), 0.0);
}
void main() {
	#include <beginnormal_vertex>
	#include <skinbase_vertex>
	#include <skinnormal_vertex>
	#include <defaultnormal_vertex>
	#include <begin_vertex>
	#include <skinning_vertex>
	#include <project_vertex>
	vec3 n = normalize(transformedNormal);
	vLight = light(n);
	vLightBack = light(-n);                 // the back of a two-sided card (brows, lashes)
	vUv = uv;
#ifdef USE_COLOR
	vColor = color;
#endif
}`;
// One fragment shader for the face and the cards (compiling a program is most of a
// head's first draw with software WebGL, so the page has two: this one single- and
// double-sided). The face (part 0): its vertex colours times the atlas of a textured
// head. Hair, brow and lash cards (the file's proxy primitives): the kind's colour times
// the strand texture, in the project renderer's two passes without multisampling
// (render/proxies.py): what is opaque enough (alpha at the material's cutoff or more) is
// drawn opaque with depth written (part 1); then the soft fringe of the brows and lashes
// is blended over it without writing depth (part 2). Hair is opaque throughout.
const FRAGMENT_SHADER = `
uniform sampler2D atlas;
uniform float useAtlas;
uniform float part;
uniform vec3 tint;
uniform float cutoff;
varying vec3 vLight;
varying vec3 vLightBack;
varying vec2 vUv;
#ifdef USE_COLOR
varying vec3 vColor;
#endif
void main() {
	vec4 t = texture2D(atlas, vUv);
	if (part < 0.5) {
		vec3 albedo = vec3(1.0);
#ifdef USE_COLOR
		albedo *= vColor;
#endif
		albedo *= mix(vec3(1.0), t.rgb, useAtlas);
		gl_FragColor = vec4(albedo * vLight, 1.0);
	} else {
		bool fringe = part > 1.5;
		if (fringe ? (t.a >= cutoff || t.a < 0.02) : t.a < cutoff) discard;
		gl_FragColor = vec4(tint * t.rgb * (gl_FrontFacing ? vLight : vLightBack), fringe ? t.a : 1.0);
	}
	#include <colorspace_fragment>
}`;

const FACE = 0;
const CARD = 1;
const FRINGE = 2;

// a part's material: every one has the same program parameters but its side (vertex
// colours on, blending chosen by the state only), so that the page compiles two programs
function partMaterial(part, { map = null, tint = new THREE.Color(1, 1, 1), cutoff = 0.5, doubleSided = false }) {
	return new THREE.ShaderMaterial({
		vertexShader: VERTEX_SHADER,
		fragmentShader: FRAGMENT_SHADER,
		vertexColors: true,
		uniforms: {
			atlas: { value: map },
			useAtlas: { value: part === FACE && map ? 1 : 0 },
			part: { value: part },
			tint: { value: tint },
			cutoff: { value: cutoff },
			keyDirection: { value: new THREE.Vector3(0.35, 0.45, 1.0).normalize() },
			keyColor: { value: new THREE.Color(0.72, 0.7, 0.67) },
			skyColor: { value: new THREE.Color(0.62, 0.62, 0.64) },
			groundColor: { value: new THREE.Color(0.4, 0.37, 0.35) },
		},
		// the face is a closed or outward-facing surface and hair cards face outwards, as
		// the project draws them; brows and lashes are two-sided
		side: doubleSided ? THREE.DoubleSide : THREE.FrontSide,
		// double-sided parts blend (the opaque pass writes alpha 1): the fringe and the
		// opaque pass of a card then share a program
		blending: doubleSided ? THREE.CustomBlending : THREE.NormalBlending,
		blendSrc: THREE.SrcAlphaFactor,
		blendDst: THREE.OneMinusSrcAlphaFactor,
		depthWrite: part !== FRINGE,
	});
}

function faceMaterial(gltfMaterial) {
	return partMaterial(FACE, { map: gltfMaterial.map || null });
}

function cardMaterial(gltfMaterial, part = CARD) {
	return partMaterial(part, { map: gltfMaterial.map || null, tint: gltfMaterial.color.clone(),
		cutoff: gltfMaterial.alphaTest || 0.5, doubleSided: gltfMaterial.side === THREE.DoubleSide });
}

// what every part's geometry has for the one program: vertex colours (white where the
// file has none) and texture coordinates (zero where it has none)
function completeGeometry(geometry) {
	const n = geometry.attributes.position.count;
	if (!geometry.attributes.color) geometry.setAttribute('color', new THREE.Float32BufferAttribute(new Float32Array(3 * n).fill(1), 3));
	if (!geometry.attributes.uv) geometry.setAttribute('uv', new THREE.Float32BufferAttribute(new Float32Array(2 * n), 2));
}

// ------------------------------------------------------------------ the file
// The page reads the file's morph targets itself, as the sparse lists they are (which
// vertices move, by how much), and hands three.js the file without them: three.js would
// expand every target to the whole mesh (300 targets x every vertex of every primitive),
// which is most of a load's time and memory, for targets the page applies on the CPU.
const GLB_MAGIC = 0x46546c67;
const CHUNK_JSON = 0x4e4f534a;
const CHUNK_BIN = 0x004e4942;

function splitGlb(buffer) {
	const dv = new DataView(buffer);
	if (buffer.byteLength < 20 || dv.getUint32(0, true) !== GLB_MAGIC) throw new Error('not a .glb');
	let json = null;
	let jsonChunk = null;
	let bin = new Uint8Array(0);
	for (let offset = 12; offset + 8 <= buffer.byteLength;) {
		const length = dv.getUint32(offset, true);
		const type = dv.getUint32(offset + 4, true);
		if (offset + 8 + length > buffer.byteLength) throw new Error('a truncated .glb');
		if (type === CHUNK_JSON && !json) {
			jsonChunk = new Uint8Array(buffer, offset + 8, length);
			json = JSON.parse(new TextDecoder().decode(jsonChunk));
		} else if (type === CHUNK_BIN) {
			bin = new Uint8Array(buffer, offset + 8, length);
		}
		offset += 8 + length;
	}
	if (!json) throw new Error('a .glb without JSON');
	return { json, jsonChunk, bin };
}

// the file with its JSON chunk rewritten in place (a shorter JSON, padded with spaces as
// the format allows): the binary chunk is not copied
function rewriteJson(buffer, jsonChunk, json) {
	const text = new TextEncoder().encode(JSON.stringify(json));
	if (text.length > jsonChunk.length) throw new Error('the JSON grew');
	jsonChunk.set(text);
	jsonChunk.fill(0x20, text.length);
	return buffer;
}

const COMPONENT = { 5121: Uint8Array, 5123: Uint16Array, 5125: Uint32Array, 5126: Float32Array };

// count values of an accessor's view: a view into the file where aligned, else a copy
function typed(json, bin, view, byteOffset, ctype, count) {
	const v = json.bufferViews[view];
	const T = COMPONENT[ctype];
	const start = (v.byteOffset || 0) + (byteOffset || 0);
	const bytes = count * T.BYTES_PER_ELEMENT;
	if (start + bytes > (v.byteOffset || 0) + v.byteLength || start + bytes > bin.length) throw new Error('an accessor beyond its view');
	const at = bin.byteOffset + start;
	if (at % T.BYTES_PER_ELEMENT === 0) return new T(bin.buffer, at, count);
	return new T(bin.slice(start, start + bytes).buffer);
}

// one morph target (a VEC3 float accessor) as { index: the vertices it moves (x3: their
// offsets into the position array), delta: their displacements }
function sparseTarget(json, bin, k) {
	const a = json.accessors[k];
	let index;
	let delta;
	if (a.bufferView === undefined && a.sparse) {
		const s = a.sparse;
		const at = typed(json, bin, s.indices.bufferView, s.indices.byteOffset, s.indices.componentType, s.count);
		index = new Uint32Array(s.count);
		for (let j = 0; j < s.count; j++) index[j] = 3 * at[j];
		delta = typed(json, bin, s.values.bufferView, s.values.byteOffset, 5126, 3 * s.count);
	} else if (a.bufferView === undefined) {
		index = new Uint32Array(0);
		delta = new Float32Array(0);
	} else {                                           // dense (another exporter's file)
		const d = Float32Array.from(typed(json, bin, a.bufferView, a.byteOffset, 5126, 3 * a.count));
		if (a.sparse) {
			const s = a.sparse;
			const at = typed(json, bin, s.indices.bufferView, s.indices.byteOffset, s.indices.componentType, s.count);
			const vs = typed(json, bin, s.values.bufferView, s.values.byteOffset, 5126, 3 * s.count);
			at.forEach((i, j) => d.set(vs.subarray(3 * j, 3 * j + 3), 3 * i));
		}
		const moved = [];
		for (let i = 0; i < d.length; i += 3) if (d[i] !== 0 || d[i + 1] !== 0 || d[i + 2] !== 0) moved.push(i);
		index = Uint32Array.from(moved);
		delta = new Float32Array(index.length * 3);
		index.forEach((i, j) => delta.set(d.subarray(i, i + 3), 3 * j));
	}
	return { index, delta };
}

// the file's head mesh: its primitives' targets and the description of how FAPs drive
// them (mesh.extras.mpeg4face), taken out of the file three.js gets (the targets'
// accessors left as stubs, so that the others keep their numbers: most of the JSON)
async function parseHead(buffer) {
	const { json, jsonChunk, bin } = splitGlb(buffer);
	const meshDef = json.meshes[0];
	const spec = meshDef.extras.mpeg4face;
	const position = json.accessors[meshDef.primitives[0].attributes.POSITION];
	const box = [position.min, position.max];
	const targets = meshDef.primitives.map((p) => (p.targets || []).map((t) => sparseTarget(json, bin, t.POSITION)));
	for (const p of meshDef.primitives) {
		for (const t of p.targets || []) json.accessors[t.POSITION] = { componentType: 5126, count: 0, type: 'VEC3' };
		delete p.targets;
	}
	delete meshDef.weights;
	delete meshDef.extras;
	const gltf = await loader.parseAsync(rewriteJson(buffer, jsonChunk, json), '');
	return { gltf, spec, box, targets };
}

// Compiling the shaders is most of a head's first draw with software WebGL: the page
// draws its two programs (single- and double-sided) on stand-ins once, while the first
// files download.
let warmed = false;
function warmUp() {
	if (warmed) return;
	warmed = true;
	const scene = new THREE.Scene();
	const bone = new THREE.Bone();
	const skeleton = new THREE.Skeleton([bone]);
	const texture = new THREE.DataTexture(new Uint8Array(4), 1, 1);
	texture.colorSpace = THREE.SRGBColorSpace;
	const geometry = new THREE.BufferGeometry();
	geometry.setAttribute('position', new THREE.Float32BufferAttribute(new Float32Array([0, 0, -1, 1, 0, -1, 0, 1, -1]), 3));
	geometry.setAttribute('normal', new THREE.Float32BufferAttribute(new Float32Array(9), 3));
	geometry.setAttribute('skinIndex', new THREE.Uint8BufferAttribute(new Uint8Array(12), 4));
	geometry.setAttribute('skinWeight', new THREE.Float32BufferAttribute(new Float32Array(12), 4));
	completeGeometry(geometry);
	const stands = [partMaterial(FACE, { map: texture }), partMaterial(CARD, { map: texture, doubleSided: true })];
	for (const m of stands) {
		const mesh = new THREE.SkinnedMesh(geometry, m);
		mesh.add(bone);
		mesh.bind(skeleton);
		scene.add(mesh);
	}
	const camera = new THREE.PerspectiveCamera();
	try {
		// drawn, not only compiled: software WebGL builds its routines for a program at
		// its first draw (the stand-ins are one triangle each, in one pixel)
		renderer.setViewport(0, 0, 1, 1);
		renderer.setScissor(0, 0, 1, 1);
		renderer.render(scene, camera);
	} catch (e) {
		// a stand-in that does not compile costs nothing but the time saved
	}
	geometry.dispose();
	for (const m of stands) m.dispose();
}

class Face {
	constructor(name, slot) {
		this.name = name;
		this.slot = slot;
		this.url = null;
		this.mesh = null;
		this.parts = [];
		this.values = new Float32Array(FAP_COUNT);
		this.frame = null;
		this.dirty = false;
		this.held = false;
		this.scene = new THREE.Scene();
		this.camera = new THREE.PerspectiveCamera(FOV_Y_DEG, 1, 0.1, 100);
		this.model = null;
		this.personalised = false;                     // the head announced is the participant's own
		this.loadedUrl = null;
		this.spec = null;                              // mesh.extras.mpeg4face of the file drawn
		this.weights = new Float32Array(0);
		this.bones = {};
		this.box = null;
		this.viewport = null;
		// the page's own clock (performance.now(), ms) for tests and tools: when the
		// participant was introduced, first drawn, first drawn with its own head; what
		// the last file took to fetch and to parse, and its size
		this.introducedAt = performance.now();
		this.shownAt = null;
		this.personalisedAt = null;
		this.fetchMs = null;
		this.parseMs = null;
		this.glbBytes = null;
		this.firstDrawMs = null;                       // the first draw (the shaders compiled, the textures uploaded)
		this.loadedAt = null;
		this.cards = 0;
	}

	async load(url) {
		this.url = url;
		const t0 = performance.now();
		const response = await fetch(url + (token ? '?token=' + encodeURIComponent(token) : ''), { cache: 'no-store' });
		if (!response.ok) throw new Error(response.status + ' ' + response.statusText);
		const buffer = await response.arrayBuffer();
		if (this.url !== url) return;                  // a newer head was announced meanwhile
		const t1 = performance.now();
		const { gltf, spec, box, targets } = await parseHead(buffer);
		if (this.url !== url) return;
		const meshes = [];
		gltf.scene.traverse((o) => { if (o.isSkinnedMesh) meshes.push(o); });
		const primitiveOf = (o, k) => {
			const a = gltf.parser.associations.get(o);
			return a && a.primitives !== undefined ? a.primitives : k;
		};
		const parts = meshes.map((mesh, k) => {
			const kind = mesh.geometry.userData.kind || null;          // a proxy's kind (its primitive's extras)
			mesh.frustumCulled = false;
			completeGeometry(mesh.geometry);
			if (kind && kind !== 'hair') {
				// the fringe pass: the same geometry (morphed with it) and skeleton, drawn after
				const fringe = new THREE.SkinnedMesh(mesh.geometry, cardMaterial(mesh.material, FRINGE));
				fringe.frustumCulled = false;
				fringe.renderOrder = 2;
				mesh.parent.add(fringe);
				fringe.bind(mesh.skeleton, mesh.bindMatrix);
			}
			mesh.material = kind ? cardMaterial(mesh.material) : faceMaterial(mesh.material);
			mesh.renderOrder = kind ? 1 : 0;
			const position = mesh.geometry.attributes.position;
			position.setUsage(THREE.DynamicDrawUsage);
			return { mesh, kind, position, base: Float32Array.from(position.array), sparse: targets[primitiveOf(mesh, k)] || [] };
		});
		const face = parts.find((p) => !p.kind) || parts[0];
		const bones = {};
		for (const b of face.mesh.skeleton.bones) bones[b.name] = b;
		if (this.model) this.scene.remove(this.model);
		this.model = gltf.scene;
		this.scene.add(gltf.scene);
		this.parts = parts;
		this.mesh = face.mesh;
		this.cards = parts.filter((p) => p.kind).length;
		this.weights = new Float32Array(spec.targets.length);
		this.spec = spec;
		this.loadedUrl = url;
		this.bones = bones;
		this.box = box;
		this.fetchMs = t1 - t0;
		this.parseMs = performance.now() - t1;
		this.glbBytes = buffer.byteLength;
		this.loadedAt = performance.now();
		this.dirty = true;
	}

	// The morph targets are applied here, not in the vertex shader: a frame moves a few of
	// the ~280 targets, each over a few hundred vertices, which is far less work than the
	// shader's loop over every target for every vertex (with software WebGL, 4x the frame
	// rate); skinning stays on the GPU.
	morph() {
		for (const part of this.parts) {
			const out = part.position.array;
			out.set(part.base);
			const n = Math.min(part.sparse.length, this.weights.length);
			for (let k = 0; k < n; k++) {
				const w = this.weights[k];
				if (w === 0) continue;
				const { index, delta } = part.sparse[k];
				for (let j = 0; j < index.length; j++) {
					const i = index[j];
					out[i] += w * delta[3 * j];
					out[i + 1] += w * delta[3 * j + 1];
					out[i + 2] += w * delta[3 * j + 2];
				}
			}
			part.position.needsUpdate = true;
		}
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
		stats.connectedAt = performance.now();
		ws.send(JSON.stringify({ token, version: 1 }));
		statusLine.textContent = 'connected';
	};
	ws.onmessage = (event) => {
		if (typeof event.data === 'string') {
			const m = JSON.parse(event.data);
			if (m.type === 'welcome') {
				stats.welcomedAt = performance.now();
			} else if (m.type === 'participant') {
				let face = faces.get(m.slot);
				if (face && face.name !== m.name) { faces.delete(m.slot); face = null; }
				if (!face) { face = new Face(m.name, m.slot); faces.set(m.slot, face); }
				face.personalised = m.personalised;
				if (face.url !== m.glb) {
					face.load(m.glb).catch((e) => { statusLine.textContent = 'cannot load ' + m.name + ': ' + e; });
					setTimeout(warmUp, 0);       // while the file downloads
				}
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
		const before = performance.now();
		renderer.render(face.scene, face.camera);
		const now = performance.now();
		if (face.shownAt === null) { face.shownAt = now; face.firstDrawMs = now - before; }
		if (face.personalisedAt === null && face.personalised && face.loadedUrl === face.url) face.personalisedAt = now;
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
		personalised: !!f.personalised && f.loadedUrl === f.url, values: Array.from(f.values), viewport: f.viewport || null,
		introducedAt: f.introducedAt, shownAt: f.shownAt, personalisedAt: f.personalisedAt, fetchMs: f.fetchMs,
		parseMs: f.parseMs, glbBytes: f.glbBytes, cards: f.cards, loadedAt: f.loadedAt, firstDrawMs: f.firstDrawMs })),
	featurePoints,
	timeFrames,
	programs: () => renderer.info.programs.length,
};

connect();
requestAnimationFrame(draw);

// STAF lookdev in the browser: the asset's own MaterialX network, as the ESSL that
// MaterialX generated from it (pipeline/render/web_view.py), drawn with WebGL2.
//
// Each view renders linear radiance into a float framebuffer; a display pass scales it
// by the exposure and shows it through the OCIO display/view the server sends (or the
// plain sRGB encoding). window.stafView is the page's
// handle for scripts and tests: `ready` (a promise), `draw()`, `state`, `timing()`,
// `loadMs` (to the first frame finished) and `loadSteps`: asset.json fetched and parsed,
// the GL contexts and display passes, the binary files fetched and uploaded, the first
// view's program compiled and linked, its first frame drawn; `textures`: per version
// the MIP level its maps start at and why (planTextures, itself there for scripts).
"use strict";

const $ = (id) => document.getElementById(id);

class ViewError extends Error {}

function showError(message) {
  const box = $("error");
  box.hidden = false;
  box.textContent = message;
  $("status").textContent = "error";
  window.stafView.error = message;
}

async function fetchBytes(url) {
  let response;
  try {
    response = await fetch(url);
  } catch (exc) {
    throw new ViewError(`${url}: could not be fetched (${exc.message})`);
  }
  if (!response.ok) {
    let detail = response.statusText;
    try {
      detail = (await response.json()).error || detail;
    } catch (_) { /* not JSON */ }
    throw new ViewError(`${url}: ${response.status} ${detail}`);
  }
  return response.arrayBuffer();
}

async function fetchJSON(url) {
  return JSON.parse(new TextDecoder().decode(await fetchBytes(url)));
}

// ------------------------------------------------------------------ small matrix maths
// Column-major 4x4 (what uniformMatrix4fv takes untransposed).
function perspective(fovYDeg, aspect, near, far) {
  const f = 1 / Math.tan((fovYDeg * Math.PI) / 360);
  return new Float32Array([f / aspect, 0, 0, 0, 0, f, 0, 0,
    0, 0, (far + near) / (near - far), -1, 0, 0, (2 * far * near) / (near - far), 0]);
}

function sub(a, b) { return [a[0] - b[0], a[1] - b[1], a[2] - b[2]]; }
function cross(a, b) {
  return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
}
function dot(a, b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
function normalize(a) { const n = Math.hypot(...a); return a.map((v) => v / n); }

function lookAt(eye, target, up) {
  const z = normalize(sub(eye, target));
  const x = normalize(cross(up, z));
  const y = cross(z, x);
  return new Float32Array([x[0], y[0], z[0], 0, x[1], y[1], z[1], 0, x[2], y[2], z[2], 0,
    -dot(x, eye), -dot(y, eye), -dot(z, eye), 1]);
}

function multiply(a, b) {
  const out = new Float32Array(16);
  for (let c = 0; c < 4; c++) {
    for (let r = 0; r < 4; r++) {
      let s = 0;
      for (let k = 0; k < 4; k++) s += a[k * 4 + r] * b[c * 4 + k];
      out[c * 4 + r] = s;
    }
  }
  return out;
}

const IDENTITY = new Float32Array([1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]);

// ---------------------------------------------------------------------------- WebGL
const DISPLAY_VS = `#version 300 es
void main() {
  vec2 p = vec2(float((gl_VertexID << 1) & 2), float(gl_VertexID & 2));
  gl_Position = vec4(p * 2.0 - 1.0, 0.0, 1.0);
}`;
const DISPLAY_FS = `#version 300 es
precision highp float;
uniform sampler2D u_image;
uniform float u_scale;
out vec4 color;
vec3 srgb(vec3 c) {
  return mix(c * 12.92, 1.055 * pow(c, vec3(1.0 / 2.4)) - 0.055, greaterThan(c, vec3(0.0031308)));
}
void main() {
  vec4 v = texelFetch(u_image, ivec2(gl_FragCoord.xy), 0);
  color = vec4(srgb(clamp(v.rgb * u_scale, 0.0, 1.0)), 1.0);
}`;

// The same pass through the OpenColorIO display/view the server sends (OCIO's own GLSL
// ES function OCIODisplay, from lin_rec709): what `staf render`'s PNGs show.
function ocioDisplayShader(text) {
  return `#version 300 es
precision highp float;
${text}
uniform sampler2D u_image;
uniform float u_scale;
out vec4 color;
void main() {
  vec4 v = texelFetch(u_image, ivec2(gl_FragCoord.xy), 0);
  color = vec4(clamp(OCIODisplay(vec4(v.rgb * u_scale, 1.0)).rgb, 0.0, 1.0), 1.0);
}`;
}

function compile(gl, type, source, what) {
  const shader = gl.createShader(type);
  gl.shaderSource(shader, source);
  gl.compileShader(shader);
  if (!gl.getShaderParameter(shader, gl.COMPILE_STATUS)) {
    const log = gl.getShaderInfoLog(shader);
    throw new ViewError(`${what}: the shader does not compile: ${log.slice(0, 400)}`);
  }
  return shader;
}

function link(gl, vs, fs, what) {
  const program = gl.createProgram();
  gl.attachShader(program, compile(gl, gl.VERTEX_SHADER, vs, `${what} (vertex)`));
  gl.attachShader(program, compile(gl, gl.FRAGMENT_SHADER, fs, `${what} (pixel)`));
  gl.linkProgram(program);
  if (!gl.getProgramParameter(program, gl.LINK_STATUS)) {
    throw new ViewError(`${what}: the program does not link: ${gl.getProgramInfoLog(program)}`);
  }
  return program;
}

const FORMATS = {
  half: { 1: ["R16F", "RED"], 2: ["RG16F", "RG"], 3: ["RGB16F", "RGB"], 4: ["RGBA16F", "RGBA"] },
  float: { 1: ["R32F", "RED"], 2: ["RG32F", "RG"], 3: ["RGB32F", "RGB"], 4: ["RGBA32F", "RGBA"] },
};

// A texture's levels as typed arrays of its file's bytes: `[w, h, data]` each.
function storedLevels(info, bytes) {
  return info.levels.map(([w, h, offset, length]) => [w, h, info.type === "half"
    ? new Uint16Array(bytes, offset, length / 2) : new Float32Array(bytes, offset, length / 4)]);
}

// Level `k` of a labels map as the nearest texel of level 0: the stored coarser levels
// average neighbouring labels into a label of neither set.
function nearestLevel(info, [w, h, data], k) {
  const lw = Math.max(1, w >> k);
  const lh = Math.max(1, h >> k);
  const c = info.channels;
  const mid = (1 << k) >> 1;
  const out = new data.constructor(lw * lh * c);
  for (let y = 0; y < lh; y++) {
    const row = Math.min((y << k) + mid, h - 1) * w;
    for (let x = 0; x < lw; x++) {
      const from = (row + Math.min((x << k) + mid, w - 1)) * c;
      for (let ch = 0; ch < c; ch++) out[(y * lw + x) * c + ch] = data[from + ch];
    }
  }
  return [lw, lh, out];
}

// `levels` (`[w, h, data]`, the finest first) as one texture, its level 0 the first: the
// STAF nodes take a level's size from level 0's, so a chain that starts lower stays
// consistent. Filtered linearly when `linear` (else nearest: float textures without
// OES_texture_float_linear, OCIO's nearest tables).
function uploadLevels(gl, info, levels, linear) {
  const texture = gl.createTexture();
  gl.bindTexture(gl.TEXTURE_2D, texture);
  gl.pixelStorei(gl.UNPACK_ALIGNMENT, 1);
  const [internal, format] = FORMATS[info.type][info.channels];
  const type = info.type === "half" ? gl.HALF_FLOAT : gl.FLOAT;
  levels.forEach(([w, h, data], level) => {
    gl.texImage2D(gl.TEXTURE_2D, level, gl[internal], w, h, 0, gl[format], type, data);
  });
  const mips = levels.length > 1;
  gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MAX_LEVEL, levels.length - 1);
  gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MIN_FILTER, linear
    ? (mips ? gl.LINEAR_MIPMAP_LINEAR : gl.LINEAR) : (mips ? gl.NEAREST_MIPMAP_NEAREST : gl.NEAREST));
  gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MAG_FILTER, linear ? gl.LINEAR : gl.NEAREST);
  gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_S, gl.CLAMP_TO_EDGE);
  gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_T, gl.CLAMP_TO_EDGE);
  return texture;
}

// A texture entry of asset.json, every level as stored.
function uploadTexture(gl, info, bytes, linear) {
  return uploadLevels(gl, info, storedLevels(info, bytes), linear);
}

// ------------------------------------------------------------------ texture level choice
// GPU memory the page lets textures take, in MiB, shared evenly by the versions drawn
// (each a WebGL context of its own on the same GPU). WebGL cannot ask how much memory a
// GPU has, and a browser that runs out loses the context (a blank canvas) rather than
// failing an upload; 1536 MiB holds a studio asset (4096^2 half-float maps, 1024 MiB with
// their MIP chains) whole and leaves a 4 GiB GPU room for the browser and the desktop.
// ?texture-memory-mib=N lowers it, never raises it.
const TEXTURE_MEMORY_MIB = 1536;

// Bytes a texel takes on the GPU: 3-channel float formats are held as 4 (D3D11 and
// Metal, under ANGLE, have no 3-channel float formats; most native drivers pad too).
function texelBytes(info) {
  return (info.channels === 3 ? 4 : info.channels) * (info.type === "half" ? 2 : 4);
}

function levelsBytes(info, levels) {
  return levels.reduce((sum, [w, h]) => sum + w * h * texelBytes(info), 0);
}

function mib(bytes) {
  const m = bytes / 2 ** 20;
  return m >= 100 ? m.toFixed(0) : m >= 1 ? m.toFixed(1) : String(Number(m.toPrecision(2)));
}

// How the network reads each of the asset's textures: "map" (a factor map, filtered
// across its MIP chain: it may start at a coarser level), "curve" (phi, N x 1 samples
// read at level 0 only: a coarser level would move them in time) or "labels" (curve-set
// labels: level 0's nearest texel).
function textureRoles(manifest) {
  const roles = {};
  for (const [key, info] of Object.entries(manifest.textures)) {
    roles[key] = info.levels[0][1] === 1 ? "curve" : "map";
  }
  for (const view of Object.values(manifest.views)) {
    for (const u of view.uniforms) {
      if (u.type !== "filename" || !(u.value in roles)) continue;
      const input = (u.path || "").split("/").pop();
      if (input === "phi") roles[u.value] = "curve";
      else if (input === "labels") roles[u.value] = "labels";
    }
  }
  return roles;
}

// The sizes of a map's levels uploaded from level `k` down: the stored chain's, or one
// level of level 0's nearest texels for labels (and a map stored without a chain).
function mapLevels(info, role, k) {
  if (role === "labels" || info.levels.length === 1) {
    return [[Math.max(1, info.levels[0][0] >> k), Math.max(1, info.levels[0][1] >> k)]];
  }
  return info.levels.slice(Math.min(k, info.levels.length - 1));
}

// The finest MIP level at which all of an asset's maps are at most `maxTextureSize` on a
// side and every texture the renderer uploads fits `budgetBytes`; one level for all the
// maps, so that they keep one resolution (the STAF nodes read A, D, R and O at one
// coordinate). Curves, the environment and OCIO's tables go whole. Limits: `{
// maxTextureSize, gpuMaxTextureSize, budgetBytes, budgetMiB, shared }`.
function planTextures(manifest, limits) {
  const { maxTextureSize, gpuMaxTextureSize, budgetBytes } = limits;
  const roles = textureRoles(manifest);
  const sizeText = maxTextureSize < gpuMaxTextureSize
    ? `MAX_TEXTURE_SIZE ${maxTextureSize} (?max-texture-size; the GPU's ${gpuMaxTextureSize})`
    : `GPU MAX_TEXTURE_SIZE ${gpuMaxTextureSize}`;
  const notes = [];
  if (limits.shared > 1) {
    notes.push(`${mib(limits.budgetMiB * 2 ** 20)} MiB for ${limits.shared} versions`);
  }
  if (limits.budgetMiB < TEXTURE_MEMORY_MIB) notes.push("?texture-memory-mib");
  const budgetText = `${mib(budgetBytes)} MiB${notes.length ? ` (${notes.join("; ")})` : ""}`;
  const whole = [
    ...Object.entries(manifest.textures).filter(([key]) => roles[key] === "curve"),
    ...Object.entries(manifest.environment).map(([key, info]) => [`environment ${key}`, info]),
    ...(manifest.display ? manifest.display.textures : []).map((t) => [`OCIO ${t.sampler}`, t]),
  ];
  let fixed = 0;
  for (const [name, info] of whole) {
    const [w, h] = info.levels[0];
    if (Math.max(w, h) > maxTextureSize) {
      throw new ViewError(`${name}: ${w}x${h} texels, more than ${sizeText}; it is not ` +
        "a map the page can draw from a coarser MIP level");
    }
    fixed += levelsBytes(info, info.levels);
  }
  const maps = Object.entries(manifest.textures).filter(([key]) => roles[key] !== "curve");
  const count = Math.max(1, ...maps.map(([, info]) => info.levels.length));
  const levels = (key, k) => mapLevels(manifest.textures[key], roles[key], k);
  // The largest map names the resolution said (the asset's maps share one size).
  const area = ([, info]) => info.levels[0][0] * info.levels[0][1];
  const reference = maps.reduce((a, b) => (!a || area(b) > area(a) ? b : a), null);
  const [fullWidth, fullHeight] = reference ? reference[1].levels[0] : [0, 0];
  let previous = null;
  for (let k = 0; k < count; k++) {
    let bytes = fixed;
    let fits = true;
    for (const [key, info] of maps) {
      const chain = levels(key, k);
      if (Math.max(chain[0][0], chain[0][1]) > maxTextureSize) fits = false;
      bytes += levelsBytes(info, chain);
    }
    const [width, height] = reference ? levels(reference[0], k)[0] : [0, 0];
    const plan = { level: k, width, height, fullWidth, fullHeight, bytes, budgetBytes,
      maxTextureSize, gpuMaxTextureSize, roles, limitedBy: previous && previous.by };
    if (!fits) {
      previous = { by: "MAX_TEXTURE_SIZE", level: k, bytes };
      continue;
    }
    if (bytes > budgetBytes) {
      previous = { by: "memory", level: k, bytes };
      continue;
    }
    if (k === 0) {
      plan.text = `full resolution ${width}x${height} (fits: ${sizeText}, ${mib(bytes)} MiB ` +
        `of ${budgetText})`;
    } else {
      plan.text = `MIP level ${k} (${width}x${height}) of ${fullWidth}x${fullHeight}: ` +
        (previous.by === "MAX_TEXTURE_SIZE" ? sizeText
          : `level ${previous.level} would take ${mib(previous.bytes)} MiB, over the ` +
            `texture budget of ${budgetText}`) + `; this level takes ${mib(bytes)} MiB`;
    }
    return plan;
  }
  throw new ViewError(`${manifest.asset} ${manifest.asset_version}: no MIP level of its ` +
    "textures fits: even the coarsest, with the curves and the environment whole, " +
    (previous.by === "MAX_TEXTURE_SIZE" ? `is larger than ${sizeText}`
      : `takes ${mib(previous.bytes)} MiB, over the texture budget of ${budgetText}`));
}

// The URL's lower limits: ?max-texture-size=N (texels) and ?texture-memory-mib=N, for
// a GPU smaller than it says and for tests; neither raises what the GPU or the page allow.
function textureLimits(params) {
  const limit = (name) => {
    const text = params.get(name);
    if (text === null) return Infinity;
    const value = Number(text);
    if (!(value > 0)) throw new ViewError(`?${name}=${text}: not a positive number`);
    return value;
  };
  return { maxTextureSize: limit("max-texture-size"), budgetMiB: limit("texture-memory-mib") };
}

function numbers(text) { return text.split(",").map(Number); }

// One asset version drawn into one canvas.
class Renderer {
  constructor(canvas, manifest, base) {
    this.canvas = canvas;
    this.manifest = manifest;
    this.base = base;
    this.programs = {};
    const gl = canvas.getContext("webgl2", { antialias: false, preserveDrawingBuffer: true });
    if (!gl) {
      throw new ViewError("WebGL2 is not available in this browser (the page needs it to run " +
        "the asset's ESSL shaders); enable hardware acceleration or use a current browser.");
    }
    this.gl = gl;
    if (!gl.getExtension("EXT_color_buffer_float")) {
      throw new ViewError("this browser's WebGL2 cannot render to float images " +
        "(EXT_color_buffer_float), which the page's linear radiance needs.");
    }
    this.floatLinear = !!gl.getExtension("OES_texture_float_linear");
    this.displays = { srgb: link(gl, DISPLAY_VS, DISPLAY_FS, "display pass (sRGB)") };
    if (manifest.display) {
      this.displays.ocio = link(gl, DISPLAY_VS, ocioDisplayShader(manifest.display.shader),
        `display pass (OCIO ${manifest.display.name})`);
    }
  }

  // Which MIP level the asset's maps start at on this GPU (planTextures), before any
  // file is fetched: a page that cannot hold the asset says so without downloading it.
  planTextures(limits, shared) {
    const gpu = this.gl.getParameter(this.gl.MAX_TEXTURE_SIZE);
    const budgetMiB = Math.min(TEXTURE_MEMORY_MIB, limits.budgetMiB);
    this.plan = planTextures(this.manifest, {
      maxTextureSize: Math.min(gpu, limits.maxTextureSize), gpuMaxTextureSize: gpu, budgetMiB,
      budgetBytes: (budgetMiB * 2 ** 20) / shared, shared,
    });
    return this.plan;
  }

  async load() {
    const gl = this.gl;
    const m = this.manifest;
    const url = (u) => this.base + u;
    const { level, roles } = this.plan;
    this.textures = {};
    const loads = Object.entries(m.textures).map(async ([key, info]) => {
      const stored = storedLevels(info, await fetchBytes(url(info.url)));
      const levels = roles[key] === "curve" ? stored
        : roles[key] === "labels" || stored.length === 1 ? [nearestLevel(info, stored[0], level)]
          : stored.slice(Math.min(level, stored.length - 1));
      this.textures[key] = uploadLevels(gl, info, levels,
        info.type === "half" || this.floatLinear);
    });
    const env = Object.entries(m.environment).map(async ([key, info]) => {
      this.textures[`environment:${key}`] = uploadTexture(gl, info,
        await fetchBytes(url(info.url)), true);
    });
    this.meshes = {};
    const meshes = Object.entries(m.geometry).map(async ([name, info]) => {
      const bytes = await fetchBytes(url(info.url));
      const n = info.vertices;
      const mesh = { count: info.indices, buffers: {} };
      const arrays = { i_position: [0, 3], i_normal: [n * 12, 3], i_texcoord_0: [n * 24, 2] };
      for (const [name, [offset, size]] of Object.entries(arrays)) {
        const buffer = gl.createBuffer();
        gl.bindBuffer(gl.ARRAY_BUFFER, buffer);
        gl.bufferData(gl.ARRAY_BUFFER, new Float32Array(bytes, offset, n * size), gl.STATIC_DRAW);
        mesh.buffers[name] = [buffer, size];
      }
      mesh.indices = gl.createBuffer();
      gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, mesh.indices);
      gl.bufferData(gl.ELEMENT_ARRAY_BUFFER, new Uint32Array(bytes, n * 32, info.indices),
        gl.STATIC_DRAW);
      this.meshes[name] = mesh;
    });
    this.tables = [];
    const tables = (m.display ? m.display.textures : []).map(async (t, k) => {
      this.tables[k] = [t.sampler, uploadTexture(gl, t, await fetchBytes(url(t.url)),
        t.linear && this.floatLinear)];
    });
    await Promise.all([...loads, ...env, ...meshes, ...tables]);
  }

  program(view) {
    if (this.programs[view]) return this.programs[view];
    const spec = this.manifest.views[view];
    if (!spec) throw new ViewError(`this asset has no view ${view}`);
    const gl = this.gl;
    const program = link(gl, spec.vertex, spec.pixel, `view ${view}`);
    const entry = { program, spec, uniforms: {}, attributes: {} };
    for (const u of spec.uniforms) {
      const loc = gl.getUniformLocation(program, u.name);
      if (loc !== null) entry.uniforms[u.name] = [loc, u];
    }
    for (const name of ["i_position", "i_normal", "i_texcoord_0", "i_geomprop_staf_timeScale",
      "i_geomprop_staf_timeOffset"]) {
      entry.attributes[name] = gl.getAttribLocation(program, name);
    }
    entry.light = Object.fromEntries(["type", "direction", "color", "intensity"].map(
      (field) => [field, gl.getUniformLocation(program, `u_lightData[0].${field}`)]));
    this.programs[view] = entry;
    return entry;
  }

  resize(width, height) {
    const gl = this.gl;
    if (this.width === width && this.height === height) return;
    this.canvas.width = width;
    this.canvas.height = height;
    this.width = width;
    this.height = height;
    if (this.framebuffer) {
      gl.deleteFramebuffer(this.framebuffer);
      gl.deleteTexture(this.colour);
      gl.deleteRenderbuffer(this.depth);
    }
    this.colour = gl.createTexture();
    gl.bindTexture(gl.TEXTURE_2D, this.colour);
    gl.texStorage2D(gl.TEXTURE_2D, 1, gl.RGBA32F, width, height);
    this.depth = gl.createRenderbuffer();
    gl.bindRenderbuffer(gl.RENDERBUFFER, this.depth);
    gl.renderbufferStorage(gl.RENDERBUFFER, gl.DEPTH_COMPONENT24, width, height);
    this.framebuffer = gl.createFramebuffer();
    gl.bindFramebuffer(gl.FRAMEBUFFER, this.framebuffer);
    gl.framebufferTexture2D(gl.FRAMEBUFFER, gl.COLOR_ATTACHMENT0, gl.TEXTURE_2D, this.colour, 0);
    gl.framebufferRenderbuffer(gl.FRAMEBUFFER, gl.DEPTH_ATTACHMENT, gl.RENDERBUFFER, this.depth);
    if (gl.checkFramebufferStatus(gl.FRAMEBUFFER) !== gl.FRAMEBUFFER_COMPLETE) {
      throw new ViewError("the float framebuffer is incomplete in this browser's WebGL2");
    }
  }

  draw(state) {
    const gl = this.gl;
    const mesh = this.meshes[state.geometry];
    if (!mesh) throw new ViewError(`this asset has no ${state.geometry} geometry`);
    const { program, spec, uniforms, attributes, light } = this.program(state.view);
    this.resize(state.width, state.height);
    gl.bindFramebuffer(gl.FRAMEBUFFER, this.framebuffer);
    gl.viewport(0, 0, this.width, this.height);
    gl.clearColor(0, 0, 0, 0);
    gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
    gl.enable(gl.DEPTH_TEST);
    gl.disable(gl.CULL_FACE);
    gl.useProgram(program);
    const cam = this.manifest.camera;
    const eye = orbit(cam.eye, cam.target, state.orbit);
    const view = lookAt(eye, cam.target, [0, 1, 0]);
    const projection = perspective(cam.fov_y_deg, this.width / this.height, cam.near, cam.far);
    const matrices = {
      u_worldMatrix: IDENTITY, u_worldInverseTransposeMatrix: IDENTITY,
      u_viewProjectionMatrix: multiply(projection, view), u_viewMatrix: view,
      u_projectionMatrix: projection,
    };
    let unit = 0;
    const bindTexture = (loc, texture) => {
      gl.activeTexture(gl.TEXTURE0 + unit);
      gl.bindTexture(gl.TEXTURE_2D, texture);
      gl.uniform1i(loc, unit);
      unit += 1;
    };
    for (const [name, [loc, u]] of Object.entries(uniforms)) {
      if (matrices[name]) {
        gl.uniformMatrix4fv(loc, false, matrices[name]);
      } else if (name === "u_envRadiance" || name === "u_envIrradiance") {
        bindTexture(loc, this.textures[`environment:${name === "u_envRadiance"
          ? "radiance" : "irradiance"}`]);
      } else if (name === spec.time) {
        gl.uniform1f(loc, state.time);
      } else if (name === "u_viewPosition") {
        gl.uniform3fv(loc, eye);
      } else if (name === "u_numActiveLightSources") {
        gl.uniform1i(loc, 1);
      } else if (name === "u_envLightIntensity") {
        gl.uniform1f(loc, state.environment ? 1 : 0);
      } else if (name === "u_envRadianceSamples") {
        // Off: no samples at all (MaterialX's FIS loop then adds nothing), not 16 of a
        // black environment: they are most of a pixel's cost.
        gl.uniform1i(loc, state.environment ? Number(u.value) : 0);
      } else if (name === "u_envRadianceMips") {
        gl.uniform1i(loc, this.manifest.environment.radiance.levels.length);
      } else if (u.type === "filename") {
        bindTexture(loc, this.textures[u.value]);
      } else if (u.value === null) {
        continue;
      } else if (u.type === "float") {
        gl.uniform1f(loc, Number(u.value));
      } else if (u.type === "integer" || u.type === "boolean") {
        gl.uniform1i(loc, u.type === "boolean" ? (u.value === "true" ? 1 : 0) : Number(u.value));
      } else if (u.type === "vector2") {
        gl.uniform2fv(loc, numbers(u.value));
      } else if (u.type === "vector3" || u.type === "color3") {
        gl.uniform3fv(loc, numbers(u.value));
      } else if (u.type === "vector4" || u.type === "color4") {
        gl.uniform4fv(loc, numbers(u.value));
      } else if (u.type === "matrix44") {
        gl.uniformMatrix4fv(loc, false, numbers(u.value));
      }
    }
    if (light.type !== null) {
      gl.uniform1i(light.type, this.manifest.light.type);
      gl.uniform3fv(light.direction, state.lightDirection);
      gl.uniform3fv(light.color, [1, 1, 1]);
      gl.uniform1f(light.intensity, state.intensity);
    }
    for (const [name, [buffer, size]] of Object.entries(mesh.buffers)) {
      const loc = attributes[name];
      if (loc < 0) continue;
      gl.bindBuffer(gl.ARRAY_BUFFER, buffer);
      gl.enableVertexAttribArray(loc);
      gl.vertexAttribPointer(loc, size, gl.FLOAT, false, 0, 0);
    }
    // The shot's per-instance time primvars: constant attributes over the draw.
    for (const [name, value] of [["i_geomprop_staf_timeScale", state.timeScale],
      ["i_geomprop_staf_timeOffset", state.timeOffset]]) {
      const loc = attributes[name];
      if (loc < 0) continue;
      gl.disableVertexAttribArray(loc);
      gl.vertexAttrib1f(loc, value);
    }
    gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, mesh.indices);
    gl.drawElements(gl.TRIANGLES, mesh.count, gl.UNSIGNED_INT, 0);
    for (const loc of Object.values(attributes)) if (loc >= 0) gl.disableVertexAttribArray(loc);
    // Display: the exposure, then OCIO's display/view or the plain sRGB encoding.
    gl.bindFramebuffer(gl.FRAMEBUFFER, null);
    gl.viewport(0, 0, this.width, this.height);
    gl.disable(gl.DEPTH_TEST);
    const display = this.displays[state.display] || this.displays.srgb;
    gl.useProgram(display);
    gl.activeTexture(gl.TEXTURE0);
    gl.bindTexture(gl.TEXTURE_2D, this.colour);
    gl.uniform1i(gl.getUniformLocation(display, "u_image"), 0);
    gl.uniform1f(gl.getUniformLocation(display, "u_scale"), 2 ** state.exposure);
    if (display === this.displays.ocio) {
      this.tables.forEach(([sampler, texture], k) => {
        gl.activeTexture(gl.TEXTURE1 + k);
        gl.bindTexture(gl.TEXTURE_2D, texture);
        gl.uniform1i(gl.getUniformLocation(display, sampler), 1 + k);
      });
    }
    gl.drawArrays(gl.TRIANGLES, 0, 3);
  }

  // Linear RGBA of the last draw, rows bottom first (for scripts).
  readLinear() {
    const gl = this.gl;
    const out = new Float32Array(this.width * this.height * 4);
    gl.bindFramebuffer(gl.FRAMEBUFFER, this.framebuffer);
    gl.readPixels(0, 0, this.width, this.height, gl.RGBA, gl.FLOAT, out);
    gl.bindFramebuffer(gl.FRAMEBUFFER, null);
    return out;
  }

  finish() {
    const pixel = new Uint8Array(4);
    this.gl.readPixels(0, 0, 1, 1, this.gl.RGBA, this.gl.UNSIGNED_BYTE, pixel);
  }
}

// The camera turned about the target: azimuth about +y, then up by the elevation
// (degrees); [0, 0] is the lookdev camera itself.
function orbit(eye, target, [azimuthDeg, elevationDeg]) {
  if (azimuthDeg === 0 && elevationDeg === 0) return eye;
  const d = sub(eye, target);
  const r = Math.hypot(...d);
  const a = Math.atan2(d[0], d[2]) + (azimuthDeg * Math.PI) / 180;
  const e = Math.max(-1.55, Math.min(1.55, Math.asin(d[1] / r) + (elevationDeg * Math.PI) / 180));
  return [target[0] + r * Math.cos(e) * Math.sin(a), target[1] + r * Math.sin(e),
    target[2] + r * Math.cos(e) * Math.cos(a)];
}

// -------------------------------------------------------------------------- the page
function directionFromAngles(azimuthDeg, elevationDeg) {
  // Where the light travels: down from elevation, from azimuth about +y (0: from +z).
  const a = (azimuthDeg * Math.PI) / 180;
  const e = (elevationDeg * Math.PI) / 180;
  return [-Math.cos(e) * Math.sin(a), -Math.sin(e), -Math.cos(e) * Math.cos(a)];
}

function anglesFromDirection(d) {
  const e = Math.asin(Math.max(-1, Math.min(1, -d[1])));
  const a = Math.atan2(-d[0], -d[2]);
  return [(a * 180) / Math.PI, (e * 180) / Math.PI];
}

async function main() {
  const params = new URLSearchParams(location.search);
  const started = performance.now();
  const manifest = await fetchJSON("data/asset.json");
  const fetched = performance.now() - started;
  const state = {
    time: 0, timeScale: 1, timeOffset: 0, view: params.get("view") || "shaded",
    geometry: params.get("geometry") || "sphere", exposure: 0, environment: false,
    width: Number(params.get("width") || 512), height: Number(params.get("height") || 512),
    lightDirection: manifest.light.direction, intensity: manifest.light.intensity,
    orbit: [0, 0], display: params.get("display") || (manifest.display ? "ocio" : "srgb"),
  };
  state.orbit = (manifest.geometry[state.geometry] || {}).orbit || [0, 0];
  window.stafView.state = state;
  $("title").textContent = `${manifest.asset} ${manifest.asset_version}`;
  document.title = `${manifest.asset} ${manifest.asset_version} - STAF lookdev`;
  $("caption").textContent = `${manifest.asset} ${manifest.asset_version}`;
  const renderers = [new Renderer($("canvas"), manifest, "")];
  if (manifest.compare) {
    $("compare-figure").hidden = false;
    $("compare-caption").textContent = `${manifest.compare.asset} ` +
      `${manifest.compare.asset_version}`;
    renderers.push(new Renderer($("compare-canvas"), manifest.compare, ""));
  }
  const limits = textureLimits(params);
  window.stafView.textures = renderers.map((r) => r.planTextures(limits, renderers.length));
  const texts = window.stafView.textures.map((plan) => plan.text);
  const texturesText = `textures: ${texts.every((t) => t === texts[0]) ? texts[0]
    : texts.map((t, k) => `${[manifest, manifest.compare][k].asset_version}: ${t}`).join("; ")}`;
  $("status").textContent = `loading… ${texturesText}`;
  const prepared = performance.now() - started;
  await Promise.all(renderers.map((r) => r.load()));
  const uploaded = performance.now() - started;
  for (const r of renderers) r.program(state.view);
  const compiled = performance.now() - started;

  for (const name of Object.keys(manifest.views)) {
    $("view").add(new Option(name.replace(".", " "), name, false, name === state.view));
  }
  if (manifest.display) {
    $("display").add(new Option(`OCIO: ${manifest.display.name}`, "ocio", false,
      state.display === "ocio"));
  }
  $("display").add(new Option("sRGB encoding, no view transform", "srgb", false,
    state.display === "srgb"));
  for (const name of Object.keys(manifest.geometry)) {
    $("geometry").add(new Option(name, name, false, name === state.geometry));
  }
  const [azimuth, elevation] = anglesFromDirection(state.lightDirection);
  $("azimuth").value = azimuth;
  $("elevation").value = elevation;
  $("intensity").value = state.intensity;

  const draw = () => {
    try {
      for (const r of renderers) r.draw(state);
    } catch (exc) {
      showError(exc.message);
      throw exc;
    }
    $("time-value").textContent = state.time.toFixed(3);
    $("exposure-value").textContent = state.exposure.toFixed(1);
    $("azimuth-value").textContent = Number($("azimuth").value).toFixed(1);
    $("elevation-value").textContent = Number($("elevation").value).toFixed(1);
    $("intensity-value").textContent = state.intensity.toFixed(2);
    window.stafView.frames += 1;
  };
  const on = (id, event, update) => $(id).addEventListener(event, () => { update(); draw(); });
  on("time", "input", () => { state.time = Number($("time").value); });
  on("time-scale", "input", () => { state.timeScale = Number($("time-scale").value); });
  on("time-offset", "input", () => { state.timeOffset = Number($("time-offset").value); });
  on("view", "change", () => { state.view = $("view").value; });
  on("geometry", "change", () => {
    state.geometry = $("geometry").value;
    state.orbit = manifest.geometry[state.geometry].orbit || [0, 0];
  });
  // Drag on a canvas to turn the camera about the object.
  for (const canvas of [$("canvas"), $("compare-canvas")]) {
    let last = null;
    canvas.addEventListener("pointerdown", (e) => { last = [e.clientX, e.clientY]; });
    window.addEventListener("pointerup", () => { last = null; });
    canvas.addEventListener("pointermove", (e) => {
      if (!last) return;
      state.orbit = [state.orbit[0] - (e.clientX - last[0]) * 0.4,
        state.orbit[1] + (e.clientY - last[1]) * 0.4];
      last = [e.clientX, e.clientY];
      draw();
    });
  }
  on("exposure", "input", () => { state.exposure = Number($("exposure").value); });
  on("display", "change", () => { state.display = $("display").value; });
  on("environment", "change", () => { state.environment = $("environment").checked; });
  on("intensity", "input", () => { state.intensity = Number($("intensity").value); });
  const aim = () => {
    state.lightDirection = directionFromAngles(Number($("azimuth").value),
      Number($("elevation").value));
  };
  on("azimuth", "input", aim);
  on("elevation", "input", aim);
  let playing = null;
  $("play").addEventListener("click", () => {
    if (playing) {
      cancelAnimationFrame(playing);
      playing = null;
      $("play").textContent = "play";
      return;
    }
    $("play").textContent = "pause";
    let last = performance.now();
    const step = (now) => {
      const max = Number($("time").max);
      state.time = (state.time + ((now - last) / 1000) * 0.25) % max;  // 4 s per unit
      last = now;
      $("time").value = state.time;
      draw();
      playing = requestAnimationFrame(step);
    };
    playing = requestAnimationFrame(step);
  });

  Object.assign(window.stafView, {
    manifest, renderers, draw,
    // Milliseconds a frame over `frames` draws, each finished before the next.
    timing(frames = 30) {
      draw();
      for (const r of renderers) r.finish();
      const t0 = performance.now();
      for (let k = 0; k < frames; k++) {
        draw();
        for (const r of renderers) r.finish();
      }
      return (performance.now() - t0) / frames;
    },
  });
  draw();
  for (const r of renderers) r.finish();
  const loaded = performance.now() - started;
  window.stafView.loadMs = loaded;
  window.stafView.loadSteps = {
    manifestMs: fetched, contextMs: prepared - fetched, filesMs: uploaded - prepared,
    shaderMs: compiled - uploaded, firstFrameMs: loaded - compiled,
  };
  $("status").textContent = `loaded in ${(loaded / 1000).toFixed(2)} s; ${texturesText}`;
}

window.stafView = { frames: 0, error: null, planTextures };
window.stafView.ready = main().catch((exc) => {
  showError(exc instanceof ViewError ? exc.message : `the page failed: ${exc.message}`);
});

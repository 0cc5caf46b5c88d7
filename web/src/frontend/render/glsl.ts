/**
 * GLSL pieces (GLSL ES 3.00), composed per mode. Naming follows
 * neuroglancer / vtk.js: `glsl_*` constants, `u*` uniforms, `MC` for model
 * coordinates ([-0.5, 0.5]^3 spans the volume box), `VSOutput` varyings.
 *
 * Every mode samples the volume through `sampleScalar(p)` with p in
 * normalised volume coordinates [0, 1]^3: the fine ROI texture inside the
 * ROI box, the coarse context texture elsewhere, each blending from its
 * previous texture while a refinement fades in (never through black).
 */

export const glsl_volumeUniforms = /* glsl */ `
precision highp float;
precision highp sampler3D;
uniform sampler3D uCtx;
uniform sampler3D uCtxPrev;
uniform sampler3D uRoi;
uniform sampler3D uRoiPrev;
uniform sampler2D uLut;
// Texture placement: texcoord = (p - min) / ext; inside test on [in0, in1).
uniform vec3 uCtxMin, uCtxExt, uCtxPrevMin, uCtxPrevExt;
uniform vec3 uRoiMin, uRoiExt, uRoiIn0, uRoiIn1;
uniform vec3 uRoiPrevMin, uRoiPrevExt, uRoiPrevIn0, uRoiPrevIn1;
uniform float uCtxFade, uRoiFade;
uniform bool uHasRoi, uHasRoiPrev;
// One texel of each layer, in normalised coordinates (for gradients).
uniform vec3 uCtxTexel, uRoiTexel;
// Display window in texture units [low, high] (slices, MIP, X-ray, MPR).
uniform vec2 uWindow;
// Range the transfer function spans, in texture units (ray casting).
uniform vec2 uTfWindow;
uniform float uThreshold;
`;

export const glsl_sampleVolume = /* glsl */ `
bool insideBox(vec3 p, vec3 a, vec3 b) {
  return all(greaterThanEqual(p, a)) && all(lessThan(p, b));
}
float texScalar(sampler3D t, vec3 tc) {
#ifdef RGBA_VOLUME
  vec4 c = texture(t, tc);
  return dot(c.rgb, vec3(0.299, 0.587, 0.114));
#else
  return texture(t, tc).r;
#endif
}
float sampleContext(vec3 p) {
  float c = texScalar(uCtx, (p - uCtxMin) / uCtxExt);
  if (uCtxFade < 1.0) c = mix(texScalar(uCtxPrev, (p - uCtxPrevMin) / uCtxPrevExt), c, uCtxFade);
  return c;
}
bool inRoi(vec3 p) {
  return uHasRoi && insideBox(p, uRoiIn0, uRoiIn1);
}
float sampleScalar(vec3 p) {
  float c = sampleContext(p);
  bool inNew = inRoi(p);
  bool inOld = uRoiFade < 1.0 && uHasRoiPrev && insideBox(p, uRoiPrevIn0, uRoiPrevIn1);
  if (!(inNew || inOld)) return c;
  float before = inOld ? texScalar(uRoiPrev, (p - uRoiPrevMin) / uRoiPrevExt) : c;
  float now = inNew ? texScalar(uRoi, (p - uRoiMin) / uRoiExt) : c;
  return mix(before, now, uRoiFade);
}
// The current textures only, no fades: for gradients and refinement, where
// a little staleness during a fade does not show and code size matters.
float sampleFine(vec3 p) {
  return inRoi(p) ? texScalar(uRoi, (p - uRoiMin) / uRoiExt) : texScalar(uCtx, (p - uCtxMin) / uCtxExt);
}
float windowed(float v) {
  return clamp((v - uWindow.x) / max(uWindow.y - uWindow.x, 1e-6), 0.0, 1.0);
}
#ifdef RGBA_VOLUME
const vec3 LUMA = vec3(0.299, 0.587, 0.114);
vec3 windowed3(vec3 c) {
  return clamp((c - uWindow.x) / max(uWindow.y - uWindow.x, 1e-6), 0.0, 1.0);
}
// The voxel's own colour (and alpha), with the same fades as sampleScalar.
vec4 sampleColour(vec3 p) {
  vec4 c = texture(uCtx, (p - uCtxMin) / uCtxExt);
  if (uCtxFade < 1.0) c = mix(texture(uCtxPrev, (p - uCtxPrevMin) / uCtxPrevExt), c, uCtxFade);
  bool inNew = inRoi(p);
  bool inOld = uRoiFade < 1.0 && uHasRoiPrev && insideBox(p, uRoiPrevIn0, uRoiPrevIn1);
  if (!(inNew || inOld)) return c;
  vec4 before = inOld ? texture(uRoiPrev, (p - uRoiPrevMin) / uRoiPrevExt) : c;
  vec4 now = inNew ? texture(uRoi, (p - uRoiMin) / uRoiExt) : c;
  return mix(before, now, uRoiFade);
}
#endif
vec3 texelAt(vec3 p) {
  return inRoi(p) ? uRoiTexel : uCtxTexel;
}
// Central-difference gradient in normalised coordinates.
vec3 gradientAt(vec3 p) {
  vec3 h = texelAt(p);
  vec3 g;
  for (int a = 0; a < 3; a++) {
    vec3 d = vec3(0.0);
    d[a] = h[a];
    g[a] = sampleFine(p + d) - sampleFine(p - d);
  }
  return g / (2.0 * h);
}
`;

export const glsl_lighting = /* glsl */ `
uniform vec3 uLightDirMC;   // towards the light, model coordinates
uniform vec3 uScaleMC;      // model extent per axis (physical aspect)
// Blinn-Phong with a head light; n and v in model coordinates.
vec3 shade(vec3 color, vec3 gradNC, vec3 viewDirMC) {
  // Gradient in normalised coordinates to model space (divide by extent).
  vec3 g = gradNC / uScaleMC;
  float gl = length(g);
  if (gl < 1e-5) return color * 0.55;
  vec3 n = -g / gl;
  vec3 v = -normalize(viewDirMC);
  if (dot(n, v) < 0.0) n = -n;
  vec3 l = normalize(uLightDirMC);
  vec3 hv = normalize(l + v);
  float diff = max(dot(n, l), 0.0);
  float spec = pow(max(dot(n, hv), 0.0), 40.0);
  return color * (0.28 + 0.72 * diff) + vec3(0.25) * spec;
}
`;

export const glsl_boxVertex = /* glsl */ `
out vec3 vPosMCVSOutput;
void main() {
  vPosMCVSOutput = position;
  gl_Position = projectionMatrix * modelViewMatrix * vec4(position, 1.0);
}
`;

/** Ray casting: DVR, MIP, X-ray (mean) and iso, chosen by MODE_* defines. */
export const glsl_raycastFragment = /* glsl */ `
in vec3 vPosMCVSOutput;
out vec4 outColor;
uniform vec3 uCameraMC;
uniform bool uOrtho;
uniform vec3 uViewDirMC;
uniform float uStep;        // in model units
uniform float uRefStep;     // opacity reference step
uniform float uSeed;
uniform bool uShade;
uniform vec3 uIsoColor;
uniform float uXrayGain;

float hash12(vec2 p) {
  vec3 p3 = fract(vec3(p.xyx) * 0.1031 + uSeed * 0.013);
  p3 += dot(p3, p3.yzx + 33.33);
  return fract((p3.x + p3.y) * p3.z);
}

vec2 hitBox(vec3 o, vec3 d) {
  vec3 inv = 1.0 / d;
  vec3 t0 = (vec3(-0.5) - o) * inv;
  vec3 t1 = (vec3(0.5) - o) * inv;
  vec3 tmin = min(t0, t1);
  vec3 tmax = max(t0, t1);
  return vec2(max(max(tmin.x, tmin.y), tmin.z), min(min(tmax.x, tmax.y), tmax.z));
}

void main() {
  vec3 dir = uOrtho ? normalize(uViewDirMC) : normalize(vPosMCVSOutput - uCameraMC);
  vec3 origin = uOrtho ? vPosMCVSOutput - dir * 4.0 : uCameraMC;
  vec2 t = hitBox(origin, dir);
  t.x = max(t.x, 0.0);
  if (t.x >= t.y) discard;
  float jitter = hash12(gl_FragCoord.xy);
  float tt = t.x + uStep * jitter;
  int maxSteps = int(ceil((t.y - t.x) / uStep)) + 1;
#if defined(MODE_DVR)
  vec4 acc = vec4(0.0);
  for (int i = 0; i < 4096; i++) {
    if (i >= maxSteps || tt > t.y) break;
    vec3 pMC = origin + dir * tt;
    vec3 p = pMC + 0.5;
#ifdef RGBA_VOLUME
    // Colour volumes: the voxel's colour, opacity from the transfer
    // function of its luminance (times its own alpha).
    vec4 rgba = sampleColour(p);
    float v = dot(rgba.rgb, LUMA);
#else
    float v = sampleScalar(p);
#endif
    vec4 c = texture(uLut, vec2(clamp((v - uTfWindow.x) / max(uTfWindow.y - uTfWindow.x, 1e-6), 0.0, 1.0), 0.5));
#ifdef RGBA_VOLUME
    c = vec4(rgba.rgb, c.a * rgba.a);
#endif
    if (c.a > 0.002) {
      float a = 1.0 - pow(1.0 - min(c.a, 0.999), uStep / uRefStep);
      vec3 col = c.rgb;
      if (uShade) col = shade(col, gradientAt(p), dir);
      acc.rgb += (1.0 - acc.a) * a * col;
      acc.a += (1.0 - acc.a) * a;
      if (acc.a > 0.985) break;   // early ray termination
    }
    tt += uStep;
  }
  outColor = acc;
#elif defined(MODE_MIP)
  float m = 0.0;
#ifdef RGBA_VOLUME
  vec3 best = vec3(0.0);
#endif
  for (int i = 0; i < 4096; i++) {
    if (i >= maxSteps || tt > t.y) break;
    vec3 p = origin + dir * tt + 0.5;
#ifdef RGBA_VOLUME
    vec4 c = sampleColour(p);
    float v = dot(c.rgb, LUMA);
    if (v > m) {
      m = v;
      best = c.rgb;
    }
#else
    m = max(m, sampleScalar(p));
#endif
    if (m >= uWindow.y) break;     // saturated: nothing brighter can show
    tt += uStep;
  }
#ifdef RGBA_VOLUME
  // The colour of the brightest voxel along the ray.
  vec3 col = windowed3(best);
  outColor = vec4(col, max(col.r, max(col.g, col.b)));
#else
  float g = windowed(m);
  outColor = vec4(vec3(g), g);   // premultiplied: black is see-through
#endif
#elif defined(MODE_XRAY)
  // Mean windowed intensity along the ray over a fixed length (the box's
  // largest extent), shown through an exponential film response: thick or
  // dense paths are bright, like the paper's simulated X-ray. The exposure
  // (uXrayGain) follows the volume's mean windowed value, so a sparse chest
  // and a dense head both land mid-grey.
  float sum = 0.0;
  for (int i = 0; i < 4096; i++) {
    if (i >= maxSteps || tt > t.y) break;
    vec3 p = origin + dir * tt + 0.5;
    sum += windowed(sampleScalar(p));
    tt += uStep;
  }
  float mean = sum * uStep / max(max(uScaleMC.x, uScaleMC.y), uScaleMC.z);
  float g = 1.0 - exp(-uXrayGain * mean);
  outColor = vec4(vec3(g), g);
#elif defined(MODE_ISO)
  float prev = sampleScalar(origin + dir * tt + 0.5);
  bool hit = false;
  vec3 p = vec3(0.0);
  for (int i = 0; i < 4096; i++) {
    if (i >= maxSteps || tt > t.y) break;
    tt += uStep;
    p = origin + dir * tt + 0.5;
    float v = sampleScalar(p);
    if (v >= uThreshold) {
      // Refine the crossing by bisection.
      float lo = tt - uStep;
      float hi = tt;
      for (int k = 0; k < 5; k++) {
        float mid = 0.5 * (lo + hi);
        if (sampleFine(origin + dir * mid + 0.5) >= uThreshold) hi = mid; else lo = mid;
      }
      p = origin + dir * hi + 0.5;
      hit = true;
      break;
    }
    prev = v;
  }
  if (!hit) discard;
#ifdef RGBA_VOLUME
  vec3 col = shade(sampleColour(p).rgb, gradientAt(p), dir);
#else
  vec3 col = shade(uIsoColor, gradientAt(p), dir);
#endif
  outColor = vec4(col, 1.0);
#endif
}
`;

/** The paper's slices: textured quads sampling the 3-D textures. */
export const glsl_slicesFragment = /* glsl */ `
in vec3 vPosMCVSOutput;
out vec4 outColor;
uniform bool uBinary;
uniform float uAlpha;       // scalar transparency: one opacity per slice
uniform float uRoiDensity;  // the ROI's slices per coarse slice (>= 1)
uniform bool uShade;
uniform vec3 uCameraMC;
void main() {
  vec3 p = clamp(vPosMCVSOutput + 0.5, vec3(0.0), vec3(1.0));
  float v = sampleScalar(p);
  float g = windowed(v);
  if (uBinary) {
    // Binary transparency = alpha test: background discarded, the rest opaque.
    if (v < uThreshold) discard;
    // The slice's own grey level (the paper's textures), optionally lit.
#ifdef RGBA_VOLUME
    vec3 col = max(windowed3(sampleColour(p).rgb), vec3(0.08));
#else
    vec3 col = vec3(mix(0.3, 1.0, g));
#endif
    if (uShade) col = shade(col, gradientAt(p), vPosMCVSOutput - uCameraMC);
    outColor = vec4(col, 1.0);
  } else {
    // An intensity texture modulated by the slice's one opacity (OpenGL's
    // GL_INTENSITY + GL_MODULATE): a texel's windowed grey is also its
    // coverage, so air is clear and bright tissue dense. The ROI's extra
    // slices get the opacity corrected for their spacing.
    float a = min(g * uAlpha, 0.999);
    if (inRoi(p)) a = 1.0 - pow(1.0 - a, 1.0 / uRoiDensity);
#ifdef RGBA_VOLUME
    vec4 rgba = sampleColour(p);
    a *= rgba.a;
    outColor = vec4(windowed3(rgba.rgb) * a, a);   // premultiplied, the voxel's colour
#else
    outColor = vec4(vec3(g) * a, a);   // premultiplied
#endif
  }
}
`;

/** MPR planes: p = origin + u * axisU + v * axisV. */
export const glsl_planeVertex = /* glsl */ `
out vec2 vUvVSOutput;
void main() {
  vUvVSOutput = uv;
  gl_Position = vec4(position.xy * 2.0, 0.0, 1.0);
}
`;

export const glsl_planeFragment = /* glsl */ `
in vec2 vUvVSOutput;
out vec4 outColor;
uniform vec3 uOrigin, uAxisU, uAxisV;
uniform vec3 uBackground;
void main() {
  vec3 p = uOrigin + vUvVSOutput.x * uAxisU + vUvVSOutput.y * uAxisV;
  if (any(lessThan(p, vec3(0.0))) || any(greaterThan(p, vec3(1.0)))) {
    outColor = vec4(uBackground, 1.0);
    return;
  }
#ifdef RGBA_VOLUME
  outColor = vec4(windowed3(sampleColour(p).rgb), 1.0);
#else
  outColor = vec4(vec3(windowed(sampleScalar(p))), 1.0);
#endif
}
`;

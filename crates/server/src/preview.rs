//! The picture of `GET /api/datasets/{id}/preview.png`: a maximum-intensity
//! projection of the store's coarse band (the overview a client receives
//! first), seen through the web client's first 3-D view, so that the page
//! can show the data before its own first frame is drawn (software GL takes
//! seconds for it) and then cross-fade to that frame.
//!
//! The geometry is the client's (`web/src/frontend/render/viewer.ts`,
//! `orbit.ts`, `web/src/base/orientation.ts`):
//!
//! - the volume box is centred on the world origin, its physical sides
//!   (level-0 dims times spacing) scaled so that the largest is 1;
//! - the world is RAS when the manifest has an orientation (the voxel axes
//!   orthonormalised as `voxelToRas` does), else the voxel axes;
//! - the camera is three.js's perspective camera (vertical field of view
//!   30°) in the orbit state of the page's `camera=` parameter, by default
//!   2.8 from the centre looking from anterior, superior up (oriented
//!   volumes: the patient's left on the viewer's right, as 3D Slicer), or
//!   from the front-left-above three-quarter view (volumes without
//!   orientation);
//! - the rays are the ray caster's: through each pixel, in model
//!   coordinates, one trilinear sample every `1 / clamp(1.2 n, 64, 640)`
//!   model units (`n` the largest side of the coarse band), stopping at
//!   the top of the window; no jitter.
//!
//! The image spans the full height of the view (NDC y from -1 to 1) and,
//! centred, the width the box needs; pixels are square. Shown at the
//! height of the canvas, horizontally centred, it lands where the 3-D view
//! draws, whatever the canvas's width. Pixels outside the volume are
//! transparent. A scalar pixel is white with alpha = the windowed maximum,
//! which is what the MIP shader's premultiplied grey over the background
//! gives; a colour pixel has the colour of the brightest sample (by luma).

use std::str::FromStr;
use volstream_codec::{Histogram, Manifest};
use volstream_store::Store;
use volstream_volume::vec3::{add, cross, dot, normalized, scale, sub, Vec3};
use volstream_volume::{Dims, Image2D, Orientation, Space, Volume, VoxelType};

/// Changes whenever the picture for the same store and parameters would
/// change (it is part of the ETag).
pub const VERSION: &str = "preview-1";
/// Rows of every preview.
pub const HEIGHT: usize = 256;
/// Widest preview (an aspect of 2:1).
pub const MAX_WIDTH: usize = 512;
/// Largest coarse band previewed (voxels); a store encoded with few levels
/// of a large volume has a bigger one, and gets a 413.
pub const MAX_COARSE_VOXELS: usize = 1 << 21;
/// tan(15°): half the client's vertical field of view.
const TAN_HALF_FOV: f64 = 0.267_949_192_431_122_7;
/// The client's default camera distance (units of the largest side).
const DEFAULT_DISTANCE: f64 = 2.8;

type V3 = Vec3;

/// Why there is no preview.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PreviewError {
    /// `camera=` is not an orbit state.
    #[error("expected qx,qy,qz,qw,distance,tx,ty,tz (8 numbers, a non-zero quaternion, 0 < distance <= 100)")]
    Camera,
    /// The coarse band is above [`MAX_COARSE_VOXELS`].
    #[error("its coarse band is {dims} voxels, above the preview limit of {MAX_COARSE_VOXELS} (the store has too few levels); use the slice endpoint")]
    TooLarge {
        /// The coarse band's dims.
        dims: Dims,
    },
    /// The coarse band cannot be read.
    #[error("reading the coarse band: {0}")]
    Store(#[from] volstream_store::StoreError),
    /// PNG encoding failed.
    #[error("encoding the PNG: {0}")]
    Png(#[from] volstream_format::FormatError),
}

/// The preview of a store as PNG bytes: from `camera` (default: the
/// client's first view) with `window` (default: the client's display
/// window). Memory: the coarse band, at most [`MAX_COARSE_VOXELS`] voxels.
///
/// # Errors
/// [`PreviewError::TooLarge`], or the store's or the PNG encoder's errors.
pub fn render_png(
    store: &Store,
    camera: Option<Camera>,
    window: Option<(f64, f64)>,
) -> Result<Vec<u8>, PreviewError> {
    let m = store.manifest();
    coarse_dims(m.dims, m.levels)?;
    let t0 = std::time::Instant::now();
    let coarse = store.decode(m.levels, None)?;
    let camera = camera.unwrap_or_else(|| Camera::default_for(m.orientation.is_some()));
    let window = window.unwrap_or_else(|| default_window(m));
    let image = render(
        &Field::from_volume(&coarse),
        &Scene::new(m),
        &camera,
        window,
    );
    let mut out = Vec::new();
    volstream_format::png_out::encode(&image, (0.0, 0.0), &mut out)?;
    tracing::debug!(
        ms = t0.elapsed().as_secs_f64() * 1e3,
        width = image.width,
        bytes = out.len(),
        "preview rendered"
    );
    Ok(out)
}

/// A camera: its position and its right, up and back (away from the view)
/// unit axes in the world.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    /// Position.
    pub eye: V3,
    /// Screen right.
    pub right: V3,
    /// Screen up.
    pub up: V3,
    /// Opposite to the viewing direction.
    pub back: V3,
}

impl Camera {
    /// The orbit camera `DEFAULT_DISTANCE` from the centre along `from`,
    /// looking at the centre with `up` up (three.js `Matrix4.lookAt`).
    fn looking_from(from: V3, up: V3) -> Camera {
        let back = normalized(from);
        let right = normalized(cross(up, back));
        let up = cross(back, right);
        Camera {
            eye: scale(back, DEFAULT_DISTANCE),
            right,
            up,
            back,
        }
    }

    /// The client's view of an oriented volume: from anterior, superior up.
    pub fn anterior() -> Camera {
        Self::looking_from([0.0, 1.0, 0.0], [0.0, 0.0, 1.0])
    }

    /// The client's view of a volume without orientation: front-left-above
    /// three-quarter, z up.
    pub fn three_quarter() -> Camera {
        Self::looking_from([-0.55, -1.0, 0.45], [0.0, 0.0, 1.0])
    }

    /// The client's default camera for a dataset (its `cameraFor`).
    pub fn default_for(oriented: bool) -> Camera {
        if oriented {
            Self::anterior()
        } else {
            Self::three_quarter()
        }
    }

    /// The camera of an orbit state: orientation `q` (x, y, z, w; unit),
    /// `distance` from `target` along the rotated +z.
    pub fn from_orbit(q: [f64; 4], distance: f64, target: V3) -> Camera {
        let rotate = |v: V3| {
            // v + 2w (u × v) + 2 u × (u × v), u the vector part.
            let u = [q[0], q[1], q[2]];
            let t = scale(cross(u, v), 2.0);
            add(add(v, scale(t, q[3])), cross(u, t))
        };
        let back = rotate([0.0, 0.0, 1.0]);
        Camera {
            eye: add(target, scale(back, distance)),
            right: rotate([1.0, 0.0, 0.0]),
            up: rotate([0.0, 1.0, 0.0]),
            back,
        }
    }
}

impl FromStr for Camera {
    type Err = PreviewError;

    /// The page's `camera=` value, `qx,qy,qz,qw,distance,tx,ty,tz`, checked
    /// as the page checks it (`parseCamera` in `web/src/base/url_state.ts`).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let v: Vec<f64> = s
            .split(',')
            .map(|x| x.trim().parse::<f64>().ok().filter(|v| v.is_finite()))
            .collect::<Option<_>>()
            .ok_or(PreviewError::Camera)?;
        let [qx, qy, qz, qw, d, tx, ty, tz] = v[..] else {
            return Err(PreviewError::Camera);
        };
        let len = (qx * qx + qy * qy + qz * qz + qw * qw).sqrt();
        if len < 1e-6 || d <= 0.0 || d > 100.0 {
            return Err(PreviewError::Camera);
        }
        Ok(Camera::from_orbit(
            [qx / len, qy / len, qz / len, qw / len],
            d,
            [tx, ty, tz],
        ))
    }
}

/// The dims of the coarse band of a `dims` volume with `levels` levels, if
/// it is small enough to preview.
fn coarse_dims(dims: Dims, levels: u32) -> Result<Dims, PreviewError> {
    let cell = 1usize.checked_shl(levels).unwrap_or(usize::MAX);
    let coarse = Dims::from_array(dims.to_array().map(|d| d.div_ceil(cell)));
    match coarse.voxel_count() {
        Some(n) if n <= MAX_COARSE_VOXELS => Ok(coarse),
        _ => Err(PreviewError::TooLarge { dims: coarse }),
    }
}

/// The voxel axes in RAS, orthonormalised from axis x, keeping the
/// handedness (`voxelToRas` of `web/src/base/orientation.ts`).
fn voxel_to_ras(o: &Orientation) -> [V3; 3] {
    let d = o
        .directions
        .map(|v| normalized(o.space.convert(Space::Ras, v)));
    let x = d[0];
    let y = normalized(sub(d[1], scale(x, dot(d[1], x))));
    let hand = if dot(d[0], cross(d[1], d[2])) < 0.0 {
        -1.0
    } else {
        1.0
    };
    [x, y, scale(cross(x, y), hand)]
}

/// Where the volume box is: the world direction of each voxel axis and the
/// box's side along it, and how level-0 voxels map to coarse ones.
#[derive(Clone, Debug, PartialEq)]
pub struct Scene {
    /// Level-0 dims.
    dims: [usize; 3],
    /// Level-0 voxels per coarse voxel along each axis (2^L).
    cell: f64,
    /// Side of the box along each voxel axis (largest 1).
    extent: V3,
    /// World direction of voxel axes x, y, z.
    axes: [V3; 3],
}

impl Scene {
    /// The scene of a manifest.
    pub fn new(m: &Manifest) -> Scene {
        let dims = m.dims.to_array();
        // The client ignores a spacing with a non-positive entry.
        let sp = m
            .spacing
            .filter(|s| s.iter().all(|&v| v > 0.0 && v.is_finite()))
            .unwrap_or([1.0; 3]);
        let phys: V3 = std::array::from_fn(|a| dims[a] as f64 * sp[a]);
        let largest = phys.iter().copied().fold(0.0, f64::max);
        Scene {
            dims,
            cell: 2f64.powi(m.levels as i32),
            extent: phys.map(|p| p / largest),
            axes: m.orientation.as_ref().map_or(
                [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
                voxel_to_ras,
            ),
        }
    }

    /// Model coordinates ([-0.5, 0.5]^3 spans the box) to the world.
    fn to_world(&self, m: V3) -> V3 {
        (0..3).fold([0.0; 3], |acc, a| {
            add(acc, scale(self.axes[a], m[a] * self.extent[a]))
        })
    }

    /// A world vector in model coordinates (the box has no translation).
    fn to_model(&self, w: V3) -> V3 {
        std::array::from_fn(|a| dot(self.axes[a], w) / self.extent[a])
    }

    /// The preview's width for `camera`: the box's widest projected corner,
    /// on both sides of the centre, plus a pixel each side.
    pub fn width(&self, camera: &Camera) -> usize {
        let mut half = 0.0f64;
        for corner in 0..8 {
            let m = [0, 1, 2].map(|a| if corner >> a & 1 == 1 { 0.5 } else { -0.5 });
            let rel = sub(self.to_world(m), camera.eye);
            let depth = -dot(rel, camera.back);
            if depth <= 1e-6 {
                // A corner behind the camera: the box may fill any width.
                return MAX_WIDTH;
            }
            half = half.max(dot(rel, camera.right).abs() / depth / TAN_HALF_FOV);
        }
        let px = (half * HEIGHT as f64 / 2.0).ceil().min(MAX_WIDTH as f64) as usize;
        (2 * (px + 1)).clamp(2, MAX_WIDTH)
    }
}

/// The coarse band as the ray caster samples it: one scalar per voxel (the
/// value, or the luma of a colour voxel) and, for colour, 8-bit RGB (as the
/// client's RGBA8 textures hold it).
#[derive(Clone, Debug)]
pub struct Field {
    dims: [usize; 3],
    scalar: Vec<f32>,
    rgb: Option<Vec<[u8; 3]>>,
}

impl Field {
    /// The field of a decoded coarse band.
    pub fn from_volume(vol: &Volume) -> Field {
        let voxel = vol.voxel();
        let bpv = voxel.bytes_per_voxel();
        let data = vol.data();
        let luma = |c: [u8; 3]| {
            0.299 * f32::from(c[0]) + 0.587 * f32::from(c[1]) + 0.114 * f32::from(c[2])
        };
        let (scalar, rgb) = match voxel {
            VoxelType::Rgba8 | VoxelType::Rgbab64 => {
                let rgb: Vec<[u8; 3]> = data
                    .chunks_exact(bpv)
                    .map(|v| {
                        if voxel == VoxelType::Rgba8 {
                            [v[0], v[1], v[2]]
                        } else {
                            // web/src/backend/texture_pack.ts: 10, 12, 10 bits to 8.
                            let c = |i: usize, max: f64| {
                                let x = f64::from(u16::from_le_bytes([v[2 * i], v[2 * i + 1]]));
                                (x / max * 255.0).round().min(255.0) as u8
                            };
                            [c(0, 1023.0), c(1, 4095.0), c(2, 1023.0)]
                        }
                    })
                    .collect();
                (rgb.iter().map(|&c| luma(c)).collect(), Some(rgb))
            }
            _ => {
                let scalar = data
                    .chunks_exact(bpv)
                    .map(|v| {
                        let mut x = 0.0;
                        voxel.for_each_component(v, |c| x = c);
                        x as f32
                    })
                    .collect();
                (scalar, None)
            }
        };
        Field {
            dims: vol.dims().to_array(),
            scalar,
            rgb,
        }
    }

    /// Clamped cell of coarse-voxel coordinate `x` along axis `a`: the
    /// lower voxel, the offset to the upper one (0 at the edge) and the
    /// fraction.
    #[inline]
    fn cell(&self, a: usize, x: f32) -> (usize, usize, f32) {
        let n = self.dims[a];
        let x = x.clamp(0.0, (n - 1) as f32);
        let i = x as usize; // x >= 0: truncation is floor
        (i, usize::from(i + 1 < n), x - i as f32)
    }

    /// The trilinear interpolation of `value` (by voxel index) at
    /// coarse-voxel coordinates `c`, clamped to the edge as the client's
    /// textures are.
    fn trilinear(&self, c: [f32; 3], value: impl Fn(usize) -> u8) -> f64 {
        let (x, dx, fx) = self.cell(0, c[0]);
        let (y, dy, fy) = self.cell(1, c[1]);
        let (z, dz, fz) = self.cell(2, c[2]);
        let (nx, nxy) = (self.dims[0], self.dims[0] * self.dims[1]);
        let mut acc = 0.0;
        for k in 0..8 {
            let (ox, wx) = if k & 1 == 1 { (dx, fx) } else { (0, 1.0 - fx) };
            let (oy, wy) = if k & 2 == 2 { (dy, fy) } else { (0, 1.0 - fy) };
            let (oz, wz) = if k & 4 == 4 { (dz, fz) } else { (0, 1.0 - fz) };
            let i = x + ox + nx * (y + oy) + nxy * (z + oz);
            acc += f64::from(value(i)) * f64::from(wx * wy * wz);
        }
        acc
    }

    /// The largest trilinear sample of `steps` samples from `start` by
    /// `delta` (coarse-voxel coordinates), and where it is; stops early at
    /// `saturate` (nothing brighter can show).
    fn max_along(
        &self,
        start: [f32; 3],
        delta: [f32; 3],
        steps: usize,
        saturate: f32,
    ) -> (f32, [f32; 3]) {
        let s = &self.scalar;
        let (nx, nxy) = (self.dims[0], self.dims[0] * self.dims[1]);
        let mut best = f32::NEG_INFINITY;
        let mut best_at = start;
        let mut c = start;
        for _ in 0..steps {
            let (x, dx, fx) = self.cell(0, c[0]);
            let (y, dy, fy) = self.cell(1, c[1]);
            let (z, dz, fz) = self.cell(2, c[2]);
            let i = x + nx * y + nxy * z;
            let (dy, dz) = (dy * nx, dz * nxy);
            let lerp = |a: f32, b: f32, f: f32| a + (b - a) * f;
            let c00 = lerp(s[i], s[i + dx], fx);
            let c10 = lerp(s[i + dy], s[i + dy + dx], fx);
            let c01 = lerp(s[i + dz], s[i + dz + dx], fx);
            let c11 = lerp(s[i + dz + dy], s[i + dz + dy + dx], fx);
            let v = lerp(lerp(c00, c10, fy), lerp(c01, c11, fy), fz);
            if v > best {
                best = v;
                best_at = c;
                if v >= saturate {
                    break;
                }
            }
            for a in 0..3 {
                c[a] += delta[a];
            }
        }
        (best, best_at)
    }
}

/// The client's default display window `[low, high]` of a dataset
/// (`defaultDisplayWindow` and `detectModality` of
/// `web/src/base/window_level.ts`): CT in HU (signed values reaching down
/// to air) W 1600 L 300; otherwise the 1st to 99.5th percentile of the
/// histogram, a background bin of over 30 % of the voxels left out. For
/// colour, in 8-bit channel units (the 16-bit luma of rgbab64 scaled).
pub fn default_window(m: &Manifest) -> (f64, f64) {
    display_window(m.voxel, m.value_range, &m.histogram)
}

/// [`default_window`] from the manifest fields it reads.
fn display_window(voxel: VoxelType, vr: [f64; 2], h: &Histogram) -> (f64, f64) {
    if matches!(voxel, VoxelType::I16 | VoxelType::I32) && vr[0] <= -900.0 && vr[1] >= 200.0 {
        return (300.0 - 800.0, 300.0 + 800.0);
    }
    let range = [h.min, if h.max > h.min { h.max } else { h.min + 1.0 }];
    let mut counts: Vec<f64> = h.counts.iter().map(|&c| c as f64).collect();
    let total: f64 = counts.iter().sum();
    if counts.len() > 1 && counts[0] > 0.3 * total {
        counts[0] = 0.0;
    }
    let lo = quantile(&counts, range, 0.01);
    let hi = quantile(&counts, range, 0.995);
    let w = (hi - lo).max((range[1] - range[0]) / 100.0).max(1e-6);
    let k = if voxel == VoxelType::Rgbab64 {
        255.0 / 65535.0
    } else {
        1.0
    };
    (lo * k, (lo + w) * k)
}

/// The value at quantile `q` of a histogram whose bins span `range`
/// (`histogramQuantile`).
fn quantile(counts: &[f64], range: [f64; 2], q: f64) -> f64 {
    let [lo, hi] = range;
    let total: f64 = counts.iter().sum();
    if total <= 0.0 || counts.is_empty() {
        return lo + q * (hi - lo);
    }
    let target = q * total;
    let mut acc = 0.0;
    for (i, &c) in counts.iter().enumerate() {
        if acc + c >= target {
            let frac = if c > 0.0 { (target - acc) / c } else { 0.0 };
            return lo + ((i as f64 + frac) / counts.len() as f64) * (hi - lo);
        }
        acc += c;
    }
    hi
}

/// Entry and exit of a ray `o + t d` through the box [-0.5, 0.5]^3, if it
/// meets it in front of the origin.
fn hit_box(o: V3, d: V3) -> Option<(f64, f64)> {
    let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
    for a in 0..3 {
        if d[a].abs() < 1e-12 {
            if o[a].abs() > 0.5 {
                return None;
            }
            continue;
        }
        let (p, q) = ((-0.5 - o[a]) / d[a], (0.5 - o[a]) / d[a]);
        t0 = t0.max(p.min(q));
        t1 = t1.min(p.max(q));
    }
    (t0 < t1).then_some((t0, t1))
}

/// Renders the preview: `HEIGHT` rows, [`Scene::width`] columns, RGBA.
/// `window` is `[low, high]` with `low < high`, in value units (8-bit
/// channel units for colour). Rows are shared out among up to 4 threads.
pub fn render(field: &Field, scene: &Scene, camera: &Camera, window: (f64, f64)) -> Image2D {
    let (h, w) = (HEIGHT, scene.width(camera));
    let mut data = vec![0u8; w * h * 4];
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get().min(4));
    let rows_each = h.div_ceil(threads);
    let rays = Rays::new(field, scene, camera, window, w);
    std::thread::scope(|s| {
        for (i, part) in data.chunks_mut(rows_each * w * 4).enumerate() {
            let rays = &rays;
            s.spawn(move || {
                for (r, row) in part.chunks_exact_mut(w * 4).enumerate() {
                    rays.row(i * rows_each + r, row);
                }
            });
        }
    });
    Image2D {
        width: w,
        height: h,
        voxel: VoxelType::Rgba8,
        data,
    }
}

/// What every ray of one preview shares.
struct Rays<'a> {
    field: &'a Field,
    camera: &'a Camera,
    scene: &'a Scene,
    width: usize,
    window: (f64, f64),
    /// Sample spacing in model units.
    step: f64,
    /// Normalised volume coordinates to coarse-voxel coordinates, per axis.
    to_voxel: V3,
    /// The camera in model coordinates.
    origin: V3,
}

impl<'a> Rays<'a> {
    fn new(
        field: &'a Field,
        scene: &'a Scene,
        camera: &'a Camera,
        window: (f64, f64),
        width: usize,
    ) -> Self {
        let nmax = field.dims.iter().copied().max().unwrap_or(1) as f64;
        Rays {
            field,
            camera,
            scene,
            width,
            window,
            step: 1.0 / (1.2 * nmax).clamp(64.0, 640.0),
            to_voxel: std::array::from_fn(|a| scene.dims[a] as f64 / scene.cell),
            origin: scene.to_model(camera.eye),
        }
    }

    /// Row `r` (from the top) into `out` (RGBA, transparent beforehand).
    fn row(&self, r: usize, out: &mut [u8]) {
        let (h, w) = (HEIGHT as f64, self.width as f64);
        let (lo, hi) = self.window;
        let span = (hi - lo).max(1e-12);
        let win = |x: f64| ((x - lo) / span).clamp(0.0, 1.0);
        let v = (h / 2.0 - r as f64 - 0.5) * 2.0 / h;
        let cam = self.camera;
        for (c, px) in out.chunks_exact_mut(4).enumerate() {
            let u = (c as f64 + 0.5 - w / 2.0) * 2.0 / h;
            let ray = add(
                add(
                    scale(cam.right, u * TAN_HALF_FOV),
                    scale(cam.up, v * TAN_HALF_FOV),
                ),
                scale(cam.back, -1.0),
            );
            let d = normalized(self.scene.to_model(ray));
            let Some((t0, t1)) = hit_box(self.origin, d) else {
                continue;
            };
            // March in coarse-voxel coordinates: c(t) = (o + t d + 0.5) k - 0.5.
            let t = t0 + 0.5 * self.step;
            let at = |t: f64| -> [f32; 3] {
                std::array::from_fn(|a| {
                    ((self.origin[a] + d[a] * t + 0.5) * self.to_voxel[a] - 0.5) as f32
                })
            };
            let start = at(t);
            let next = at(t + self.step);
            let delta: [f32; 3] = std::array::from_fn(|a| next[a] - start[a]);
            let steps = if t <= t1 {
                ((t1 - t) / self.step).floor() as usize + 1
            } else {
                0
            };
            let (best, best_at) = self.field.max_along(start, delta, steps, hi as f32);
            if steps == 0 {
                continue;
            }
            let (rgb, alpha) = match &self.field.rgb {
                None => ([1.0; 3], win(f64::from(best))),
                Some(rgb) => {
                    let col: V3 = std::array::from_fn(|ch| {
                        win(self.field.trilinear(best_at, |i| rgb[i][ch]))
                    });
                    let a = col[0].max(col[1]).max(col[2]);
                    (if a > 0.0 { scale(col, 1.0 / a) } else { col }, a)
                }
            };
            if alpha > 0.0 {
                for ch in 0..3 {
                    px[ch] = (rgb[ch] * 255.0).round() as u8;
                }
                px[3] = (alpha * 255.0).round() as u8;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: V3, b: V3) -> bool {
        (0..3).all(|i| (a[i] - b[i]).abs() < 1e-9)
    }

    #[test]
    fn the_anterior_view_puts_the_patients_left_on_the_right_and_superior_up() {
        let c = Camera::anterior();
        assert!(close(c.eye, [0.0, 2.8, 0.0]));
        assert!(close(c.right, [-1.0, 0.0, 0.0]));
        assert!(close(c.up, [0.0, 0.0, 1.0]));
    }

    #[test]
    fn an_orbit_state_gives_the_camera_of_its_quaternion() {
        // The anterior view as the page writes it into camera=: lookAt's
        // quaternion (0, 0.7071, 0.7071, 0) (x, y, z, w).
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let c: Camera = format!("0,{h},{h},0,2.8,0,0,0").parse().unwrap();
        let a = Camera::anterior();
        assert!(close(c.eye, a.eye) && close(c.right, a.right) && close(c.up, a.up));
        // Identity: looking down -z from +z; a target moves the eye.
        let c: Camera = "0,0,0,2,1.5,0.1,0,0".parse().unwrap();
        assert!(close(c.eye, [0.1, 0.0, 1.5]));
        assert!(close(c.right, [1.0, 0.0, 0.0]));
        for bad in [
            "",
            "1,2,3",
            "0,0,0,0,2,0,0,0",
            "0,0,0,1,0,0,0,0",
            "0,0,0,1,2,0,0,x",
        ] {
            assert!(
                matches!(bad.parse::<Camera>(), Err(PreviewError::Camera)),
                "{bad:?}"
            );
        }
    }

    #[test]
    fn an_lps_header_is_turned_into_ras() {
        let o = Orientation::identity(Space::Lps);
        let m = voxel_to_ras(&o);
        assert!(close(m[0], [-1.0, 0.0, 0.0]));
        assert!(close(m[1], [0.0, -1.0, 0.0]));
        assert!(close(m[2], [0.0, 0.0, 1.0]));
        // A left-handed grid keeps its reflection.
        let o = Orientation {
            space: Space::Ras,
            directions: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]],
        };
        assert!(close(voxel_to_ras(&o)[2], [0.0, 0.0, -1.0]));
    }

    #[test]
    fn quantiles_follow_the_client() {
        // Four bins over 0..400, 25 voxels each: the 1st percentile is 1 % of
        // the way through bin 0, the 99.5th half a bin from the top.
        let c = [25.0; 4];
        assert!((quantile(&c, [0.0, 400.0], 0.01) - 4.0).abs() < 1e-9);
        assert!((quantile(&c, [0.0, 400.0], 0.995) - 398.0).abs() < 1e-9);
        assert_eq!(quantile(&[0.0; 4], [0.0, 400.0], 0.5), 200.0);
    }

    /// The same cases and numbers as web/test/preview.test.ts checks of the
    /// client's `defaultDisplayWindow`.
    #[test]
    fn the_default_window_is_the_clients() {
        let hist = |counts: Vec<u64>, min: f64, max: f64| Histogram {
            source: volstream_codec::HistogramSource::Value,
            min,
            max,
            counts,
        };
        let close = |a: (f64, f64), b: (f64, f64)| {
            assert!(
                (a.0 - b.0).abs() < 1e-9 && (a.1 - b.1).abs() < 1e-9,
                "{a:?} != {b:?}"
            )
        };
        // A background bin of most voxels is left out.
        let h = hist(
            (0..256u64)
                .map(|i| match i {
                    0 => 100_000,
                    1..=9 => 0,
                    _ => i,
                })
                .collect(),
            0.0,
            1000.0,
        );
        close(
            display_window(VoxelType::U16, [0.0, 1000.0], &h),
            (108.355_034_722_222_17, 997.503_446_691_176_6),
        );
        let h = hist((0..256u64).map(|i| i % 7 + 1).collect(), -50.0, 205.0);
        close(
            display_window(VoxelType::I8, [-50.0, 205.0], &h),
            (-45.979_765_625, 203.641_992_187_5),
        );
        // CT in HU: W 1600 L 300.
        close(
            display_window(VoxelType::I16, [-1024.0, 3071.0], &h),
            (-500.0, 1100.0),
        );
    }

    #[test]
    fn a_large_coarse_band_is_refused() {
        let d = |x, y, z| Dims::new(x, y, z);
        assert_eq!(coarse_dims(d(256, 256, 133), 2).unwrap(), d(64, 64, 34));
        assert_eq!(coarse_dims(d(64, 64, 93), 1).unwrap(), d(32, 32, 47));
        // 128³ is the limit; one more slice is too many.
        assert!(coarse_dims(d(256, 256, 256), 1).is_ok());
        let e = coarse_dims(d(256, 256, 258), 1).unwrap_err();
        assert!(matches!(e, PreviewError::TooLarge { dims } if dims == d(128, 128, 129)));
        assert!(e.to_string().contains("above the preview limit"), "{e}");
    }

    /// An 8×6×5 coarse band of a 32×24×20 volume, in an unrotated box.
    fn small_scene() -> (Field, Scene) {
        let field = Field {
            dims: [8, 6, 5],
            scalar: (0..240).map(|i| (i % 17) as f32 * 10.0).collect(),
            rgb: None,
        };
        let scene = Scene {
            dims: [32, 24, 20],
            cell: 4.0,
            extent: [1.0, 0.75, 0.625],
            axes: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        };
        (field, scene)
    }

    proptest::proptest! {
        #![proptest_config(proptest::test_runner::Config::with_cases(32))]

        /// Whatever a client sends as `camera=`, parsing answers Ok or Err.
        #[test]
        fn any_camera_text_parses_or_is_refused(s in ".{0,80}") {
            let _ = s.parse::<Camera>();
        }

        /// Every camera the parser accepts, near or absurdly far (targets up
        /// to 1e300), renders a picture of the preview's shape: the ray
        /// march is bounded by the box, never by the camera's numbers.
        #[test]
        fn every_accepted_camera_renders_a_bounded_picture(
            q in proptest::array::uniform4(-2.0f64..2.0),
            d in proptest::prop_oneof![0.0f64..3.0, 0.0f64..150.0],
            t in proptest::array::uniform3(proptest::prop_oneof![-1.0f64..1.0, -1e300f64..1e300]),
        ) {
            let text = format!("{},{},{},{},{d},{},{},{}", q[0], q[1], q[2], q[3], t[0], t[1], t[2]);
            if let Ok(camera) = text.parse::<Camera>() {
                let (field, scene) = small_scene();
                let image = render(&field, &scene, &camera, (0.0, 160.0));
                proptest::prop_assert_eq!(image.height, HEIGHT);
                proptest::prop_assert!((2..=MAX_WIDTH).contains(&image.width));
                proptest::prop_assert_eq!(image.data.len(), image.width * image.height * 4);
            }
        }
    }

    #[test]
    fn the_default_camera_sees_the_volume() {
        let (field, scene) = small_scene();
        let image = render(&field, &scene, &Camera::three_quarter(), (0.0, 160.0));
        let opaque = image.data.chunks_exact(4).filter(|p| p[3] > 0).count();
        assert!(opaque > image.width * image.height / 10, "{opaque} pixels");
    }

    #[test]
    fn rays_enter_and_leave_the_box() {
        assert_eq!(hit_box([0.0, 0.0, 3.0], [0.0, 0.0, -1.0]), Some((2.5, 3.5)));
        assert_eq!(hit_box([0.0, 0.9, 3.0], [0.0, 0.0, -1.0]), None);
        // From inside: from the origin of the ray.
        assert_eq!(hit_box([0.0, 0.0, 0.0], [1.0, 0.0, 0.0]), Some((0.0, 0.5)));
    }
}

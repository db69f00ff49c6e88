//! The camera's image: a seeded, anti-aliased Mono8 picture of the object
//! as the camera sees it, rendered into a caller-supplied buffer.
//!
//! The delay line ([`crate::DelayLine`]) models *when* a measurement
//! arrives; this module and the estimator
//! ([`estimate_orientation`](crate::estimate_orientation)) model
//! *what* it is made from, so that the estimator's error (edge
//! quantisation, sensor noise, blur) comes from an image rather than from
//! an assumed Gaussian.
//!
//! # Frames and conventions
//!
//! - World (`docs/model.md#frames`): x right, y up, metres; θ_o clockwise-
//!   positive; object axes e_x = (cos θ_o, −sin θ_o), e_y = (sin θ_o,
//!   cos θ_o); the object is a W_o × H_o rectangle (side W_o along e_x,
//!   H_o along e_y) centred at (x_o, y_o).
//! - Image: column u to the right, **row v downwards** (Mono8, row-major:
//!   pixel (u, v) is `buf[v * width + u]`). Pixel (u, v) has its centre at
//!   the integer coordinates (u, v) and covers [u − ½, u + ½] × [v − ½,
//!   v + ½]: the OpenCV convention, so that centroids in pixels mean the
//!   same thing to anyone who reads the frame.
//! - The camera looks at the hand plane as Fig. 1 shows it, not mirrored,
//!   with square pixels of side `s` = [`ImageConfig::pixel_size_m`] and the
//!   optical centre ((W − 1)/2, (H − 1)/2) on the world point `look_at_m`
//!   = (x_c, y_c):
//!
//!   u = (W − 1)/2 + (x − x_c)/s,    v = (H − 1)/2 − (y − y_c)/s.
//!
//!   The minus sign is the only place where "rows go down while y goes
//!   up" enters: a point higher on the hand is on a smaller row.
//! - Consequence for angles: the world direction at clockwise angle θ from
//!   +x, (cos θ, −sin θ), is (cos θ, +sin θ) in (u, v). On screen this is
//!   the *same* clockwise angle, measured from +u towards +v (down). So
//!   θ_o needs no sign flip between the world and the picture; the object
//!   axes in the image are e_x ↦ (cos θ_o, sin θ_o) and e_y ↦ (sin θ_o,
//!   −cos θ_o), and a positive θ_o turns the object clockwise on screen
//!   (its top end moves right).
//!
//! # Rendering
//!
//! Each pixel gets background + coverage · (object − background) + noise,
//! rounded and saturated to 0..=255, where coverage is the exact area of
//! the pixel square inside the rectangle (analytic anti-aliasing). The
//! sub-pixel information in the edge pixels is what lets the moment
//! estimator reach a thousandth of a degree (0.0007° over a ±20° sweep);
//! the binary mask of the same frames gives 0.026°, forty times worse.
//!
//! - Each row is split analytically into runs: background, edge,
//!   interior, edge, background. The background and interior runs are
//!   fills, so the cost of a row hardly depends on the object's size.
//! - Edge pixels crossed by one edge get the closed-form area cut from a
//!   unit square by a straight line (`EdgeCdf`): exact.
//! - The few pixels at a corner (crossed by two edges) are clipped
//!   exactly (Sutherland–Hodgman on the pixel square, shoelace area).
//!
//! Optional box blur (radius r, a (2r + 1)² uniform kernel, zero-padded:
//! the scene beyond the frame is background) is applied to the coverage
//! before noise and quantisation, as optics blur before the sensor adds
//! noise. It runs on the bounding box grown by r, in scratch buffers
//! allocated once by [`Renderer::new`].
//!
//! # Noise
//!
//! Gaussian sensor noise of standard deviation `noise_std` grey levels,
//! independent per pixel. A per-pixel ziggurat draw (rand_distr's
//! `StandardNormal` on ChaCha8) costs 2.2 ms per 640 × 480 frame here,
//! too slow for a real-time process; so the renderer draws, once, a table
//! of 65,536 standard normal values (symmetric ±pairs, rescaled to exactly
//! zero mean and unit variance) and each pixel picks one of them with a
//! 16-bit index from a ChaCha8 stream. The marginal distribution is that
//! empirical Gaussian (tails end near 4.3σ); pixels are i.i.d.
//!
//! The indices of frame `seq` come from `ChaCha8Rng::seed_from_u64(seed)`
//! on stream `seq`, one per pixel in raster order, whatever the pose. So a
//! frame's noise depends only on (seed, seq), as a frame's fate does in
//! [`crate::FrameSource`]: reproducible, independent of which frames were
//! rendered before, and common to runs that differ only in the pose.
//!
//! # Cost (measured)
//!
//! Per 640 × 480 frame, release build, default object near θ_o = 7.3°,
//! 500 frames on one core of a 2-core AMD EPYC VM shared with other builds
//! (best / mean): sharp 0.05 / 0.07 ms; noise σ = 5: 0.51 / 0.55 ms, of
//! which 0.23 ms is the ChaCha8 stream itself; noise and a radius-2 blur:
//! 0.75 / 0.85 ms. Re-measure with the ignored test
//! `bench_render_and_estimate` (`--release -- --ignored --nocapture`).

use std::fmt;
use std::ops::Range;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::ConfigError;

/// Object side W_o along e_x, m (`docs/model.md#parameters`).
pub const OBJECT_WIDTH_M: f64 = 0.0517;
/// Object side H_o along e_y, m (`docs/model.md#parameters`).
pub const OBJECT_HEIGHT_M: f64 = 0.080;
/// The object's nominal centre (x_o, y_o) at the Table II grasp, m: where
/// the default camera looks.
pub const NOMINAL_OBJECT_CENTRE_M: [f64; 2] = [0.0054, 0.094];
/// Default frame width, pixels.
pub const DEFAULT_WIDTH: usize = 640;
/// Default frame height, pixels.
pub const DEFAULT_HEIGHT: usize = 480;

/// Entries of the noise table: indexed by 16 random bits.
const NOISE_TABLE_LEN: usize = 1 << 16;
/// Seed of the noise table. Fixed, not the configured seed: the table is a
/// constant of the model (a sampled Gaussian), the seed chooses which of
/// its entries each pixel gets.
const NOISE_TABLE_SEED: u64 = 0x5EED_7AB1_E000_0001;
/// Largest accepted blur radius, pixels: beyond it the image says little
/// about a 200-pixel object and the "camera" is no longer a camera.
const MAX_BLUR_RADIUS: usize = 64;

/// What the camera sees and how: geometry, grey levels, noise, blur.
///
/// The default is a 640 × 480 Mono8 camera at 0.25 mm/pixel looking at the
/// object's nominal centre: the 51.7 mm × 80 mm object covers about 207 ×
/// 320 pixels, a good part of the frame, and stays inside it for
/// |θ_o| ≤ 20° and a few millimetres of translation. Background 40,
/// object 200 (a bright object on a dark table, neither level near
/// saturation so that noise is not clipped), no noise, no blur.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImageConfig {
    /// Frame width W, pixels (columns).
    pub width: usize,
    /// Frame height H, pixels (rows).
    pub height: usize,
    /// Side of a (square) pixel on the hand plane, m.
    pub pixel_size_m: f64,
    /// The world point (x_c, y_c) on the optical centre ((W − 1)/2,
    /// (H − 1)/2), m.
    pub look_at_m: [f64; 2],
    /// Object side W_o along e_x, m.
    pub object_width_m: f64,
    /// Object side H_o along e_y, m.
    pub object_height_m: f64,
    /// Grey level of the background (coverage 0).
    pub background_level: u8,
    /// Grey level of the object (coverage 1); must differ from the
    /// background, and may be darker.
    pub object_level: u8,
    /// Standard deviation of the sensor noise, grey levels (0: none).
    pub noise_std: f64,
    /// Box-blur radius r, pixels (0: none); the kernel is (2r + 1)².
    pub blur_radius: usize,
    /// Seed of the sensor noise (see the module documentation).
    pub seed: u64,
}

impl Default for ImageConfig {
    fn default() -> Self {
        Self {
            width: DEFAULT_WIDTH,
            height: DEFAULT_HEIGHT,
            pixel_size_m: 0.25e-3,
            look_at_m: NOMINAL_OBJECT_CENTRE_M,
            object_width_m: OBJECT_WIDTH_M,
            object_height_m: OBJECT_HEIGHT_M,
            background_level: 40,
            object_level: 200,
            noise_std: 0.0,
            blur_radius: 0,
            seed: 1,
        }
    }
}

impl ImageConfig {
    /// Bytes of one frame, width · height (307,200 for the default).
    pub fn frame_len(&self) -> usize {
        self.width.saturating_mul(self.height)
    }

    /// The geometry of this camera.
    pub fn camera(&self) -> CameraModel {
        CameraModel {
            width: self.width,
            height: self.height,
            pixel_size_m: self.pixel_size_m,
            look_at_m: self.look_at_m,
        }
    }

    /// Checks every field, so that a bad configuration is refused before a
    /// frame is rendered, with the field, its value and what is accepted.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.width == 0 || self.width > i32::MAX as usize {
            return Err(ConfigError::new("width", self.width, "an integer >= 1"));
        }
        if self.height == 0 || self.height > i32::MAX as usize {
            return Err(ConfigError::new("height", self.height, "an integer >= 1"));
        }
        if self.width.checked_mul(self.height).is_none() {
            return Err(ConfigError::new(
                "height",
                self.height,
                "width * height representable in usize",
            ));
        }
        check_positive("pixel_size_m", self.pixel_size_m)?;
        for v in self.look_at_m {
            if !v.is_finite() {
                return Err(ConfigError::new("look_at_m", v, "finite coordinates"));
            }
        }
        check_positive("object_width_m", self.object_width_m)?;
        check_positive("object_height_m", self.object_height_m)?;
        if self.object_level == self.background_level {
            return Err(ConfigError::new(
                "object_level",
                self.object_level,
                "a grey level different from background_level",
            ));
        }
        if !(self.noise_std.is_finite() && self.noise_std >= 0.0) {
            return Err(ConfigError::new(
                "noise_std",
                self.noise_std,
                "a finite number >= 0",
            ));
        }
        if self.blur_radius > MAX_BLUR_RADIUS {
            return Err(ConfigError::new(
                "blur_radius",
                self.blur_radius,
                "an integer in [0, 64]",
            ));
        }
        Ok(())
    }
}

fn check_positive(field: &'static str, v: f64) -> Result<(), ConfigError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(ConfigError::new(field, v, "a finite number > 0"))
    }
}

/// The camera's geometry: the affine map between the hand plane (x right,
/// y up, m) and the image (u right, v **down**, pixels, centres at
/// integers). See the module documentation for the formulas.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraModel {
    /// Frame width, pixels.
    pub width: usize,
    /// Frame height, pixels.
    pub height: usize,
    /// Side of a pixel on the hand plane, m.
    pub pixel_size_m: f64,
    /// World point on the optical centre, m.
    pub look_at_m: [f64; 2],
}

impl CameraModel {
    /// The optical centre ((W − 1)/2, (H − 1)/2), pixels: the image of
    /// `look_at_m`.
    pub fn optical_centre_px(&self) -> [f64; 2] {
        [
            (self.width as f64 - 1.0) * 0.5,
            (self.height as f64 - 1.0) * 0.5,
        ]
    }

    /// World point (x, y), m → image point [u, v], pixels. v grows as y
    /// falls.
    pub fn world_to_pixel(&self, p: [f64; 2]) -> [f64; 2] {
        let c = self.optical_centre_px();
        [
            c[0] + (p[0] - self.look_at_m[0]) / self.pixel_size_m,
            c[1] - (p[1] - self.look_at_m[1]) / self.pixel_size_m,
        ]
    }

    /// Image point [u, v], pixels → world point (x, y), m: the inverse of
    /// [`world_to_pixel`](Self::world_to_pixel), to turn a centroid back
    /// into (x_o, y_o).
    pub fn pixel_to_world(&self, px: [f64; 2]) -> [f64; 2] {
        let c = self.optical_centre_px();
        [
            self.look_at_m[0] + (px[0] - c[0]) * self.pixel_size_m,
            self.look_at_m[1] - (px[1] - c[1]) * self.pixel_size_m,
        ]
    }

    /// The object axes e_x and e_y of orientation θ_o as unit vectors in
    /// (u, v): (cos θ_o, sin θ_o) and (sin θ_o, −cos θ_o). The world's
    /// (cos θ, −sin θ) and (sin θ, cos θ) with the v component negated.
    pub fn object_axes_px(theta_rad: f64) -> ([f64; 2], [f64; 2]) {
        let (s, c) = theta_rad.sin_cos();
        ([c, s], [s, -c])
    }
}

/// A frame that cannot be rendered or read as asked. These are caller
/// errors (a wrong buffer, a wrong call), reported rather than panicking
/// because the buffer is usually shared memory loaned by the transport.
#[derive(Debug, Clone, PartialEq)]
pub enum ImageError {
    /// The buffer does not hold exactly width · height bytes.
    BufferSize {
        /// width · height.
        expected: usize,
        /// The buffer's length.
        actual: usize,
    },
    /// A zero dimension, or width · height not representable.
    Dimensions {
        /// Width passed.
        width: usize,
        /// Height passed.
        height: usize,
    },
    /// A pose component is NaN or infinite.
    NonFinitePose([f64; 3]),
    /// The estimator configuration is refused.
    Config(ConfigError),
}

impl fmt::Display for ImageError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::BufferSize { expected, actual } => write!(
                f,
                "image: buffer of {actual} bytes, expected width * height = {expected}"
            ),
            Self::Dimensions { width, height } => {
                write!(f, "image: {width} x {height} is not a frame size")
            }
            Self::NonFinitePose(p) => write!(f, "image: non-finite pose {p:?}"),
            Self::Config(e) => write!(f, "image: {e}"),
        }
    }
}

impl std::error::Error for ImageError {}

/// Width · height as a buffer length, refusing zero or overflowing sizes.
pub(crate) fn frame_len(width: usize, height: usize) -> Result<usize, ImageError> {
    match width.checked_mul(height) {
        Some(n) if n > 0 => Ok(n),
        _ => Err(ImageError::Dimensions { width, height }),
    }
}

/// Distribution of n · (p − centre) for p uniform on a unit pixel square,
/// n = (cos α, sin α): the sum of two uniforms of widths |cos α| and
/// |sin α|, a trapezoid. Its CDF at d is the exact area of the pixel on
/// the side n · (p − centre) ≤ d of a straight edge, which is the coverage
/// of a pixel crossed by one edge of the object.
#[derive(Debug, Clone, Copy)]
pub(crate) struct EdgeCdf {
    /// Half-width of the support, (|cos| + |sin|)/2.
    outer: f64,
    /// Half-width of the linear part, ||cos| − |sin||/2.
    inner: f64,
    /// 1 / max(|cos|, |sin|) (≥ 1/√2, never infinite).
    inv_long: f64,
    /// 1 / (2 |cos| |sin|), or 0 when axis-aligned (the quadratic parts
    /// then have zero width and are never reached).
    inv_2ab: f64,
}

impl EdgeCdf {
    pub(crate) fn new(n: [f64; 2]) -> Self {
        let (x, y) = (n[0].abs(), n[1].abs());
        let (long, short) = if x >= y { (x, y) } else { (y, x) };
        Self {
            outer: 0.5 * (long + short),
            inner: 0.5 * (long - short),
            inv_long: 1.0 / long,
            inv_2ab: if short > 0.0 {
                0.5 / (long * short)
            } else {
                0.0
            },
        }
    }

    /// Area of the pixel where n · (p − centre) ≤ d.
    #[inline]
    pub(crate) fn cdf(&self, d: f64) -> f64 {
        if d <= -self.outer {
            0.0
        } else if d >= self.outer {
            1.0
        } else if d < -self.inner {
            let e = d + self.outer;
            e * e * self.inv_2ab
        } else if d > self.inner {
            let e = self.outer - d;
            1.0 - e * e * self.inv_2ab
        } else {
            0.5 + d * self.inv_long
        }
    }
}

/// The object's footprint in one frame, in pixels.
#[derive(Debug, Clone, Copy)]
struct Footprint {
    /// Centre [u, v].
    c: [f64; 2],
    /// e_x and e_y in (u, v).
    ex: [f64; 2],
    ey: [f64; 2],
    /// Half sides along e_x and e_y.
    a: f64,
    b: f64,
    /// Coverage across an edge (the same for both axes: the trapezoid
    /// depends on |cos θ| and |sin θ| only).
    edge: EdgeCdf,
    /// Half-width of that trapezoid's support: a pixel whose centre is
    /// further than this from every edge is fully in or fully out.
    h: f64,
    /// Bounding box, inclusive pixel indices; None if off-frame.
    cols: Option<(usize, usize)>,
    rows: Option<(usize, usize)>,
}

/// A pixel's content before noise and quantisation.
#[derive(Debug, Clone, Copy)]
enum Px {
    Background,
    Object,
    /// Coverage in (0, 1).
    Partial(f32),
}

impl Footprint {
    fn new(camera: &CameraModel, config: &ImageConfig, pose: [f64; 3]) -> Self {
        let c = camera.world_to_pixel([pose[0], pose[1]]);
        let (ex, ey) = CameraModel::object_axes_px(pose[2]);
        let a = 0.5 * config.object_width_m / config.pixel_size_m;
        let b = 0.5 * config.object_height_m / config.pixel_size_m;
        let edge = EdgeCdf::new(ex);
        let h = edge.outer;
        // Half extents of the rectangle along u and v, plus the half pixel
        // a touching pixel may stick out.
        let hu = a * ex[0].abs() + b * ey[0].abs() + 0.5;
        let hv = a * ex[1].abs() + b * ey[1].abs() + 0.5;
        Self {
            c,
            ex,
            ey,
            a,
            b,
            edge,
            h,
            cols: index_range(c[0] - hu, c[0] + hu, camera.width),
            rows: index_range(c[1] - hv, c[1] + hv, camera.height),
        }
    }

    /// Content of pixel (u, v), given t0 = (p − c) · e_x and s0 = (p − c) ·
    /// e_y at column 0 of the row.
    #[inline]
    fn pixel(&self, u: usize, t0: f64, s0: f64) -> Px {
        let uf = u as f64;
        let t = t0 + self.ex[0] * uf;
        let s = s0 + self.ey[0] * uf;
        let (at, as_) = (t.abs(), s.abs());
        if at >= self.a + self.h || as_ >= self.b + self.h {
            return Px::Background;
        }
        if at <= self.a - self.h && as_ <= self.b - self.h {
            return Px::Object;
        }
        let ct = self.edge.cdf(self.a - t) - self.edge.cdf(-self.a - t);
        let cs = self.edge.cdf(self.b - s) - self.edge.cdf(-self.b - s);
        let cov = if ct < 1.0 && cs < 1.0 {
            // A corner: two edges cross the pixel, the product of the two
            // slab coverages is not the area any more.
            self.clip_coverage(t0, s0, uf)
        } else {
            ct * cs
        };
        if cov <= 0.0 {
            Px::Background
        } else if cov >= 1.0 {
            Px::Object
        } else {
            Px::Partial(cov as f32)
        }
    }

    /// Row constants t0, s0 for row v (column 0).
    #[inline]
    fn row_start(&self, v: usize) -> (f64, f64) {
        let du = -self.c[0];
        let dv = v as f64 - self.c[1];
        (
            du * self.ex[0] + dv * self.ex[1],
            du * self.ey[0] + dv * self.ey[1],
        )
    }

    /// The columns of row v, as half-open ranges `outer` ⊇ `inner`: pixels
    /// outside `outer` are background, pixels in `inner` object, the rest
    /// (at most a few per edge) need [`pixel`](Self::pixel). Found
    /// analytically, so that the interior is a fill and the cost of a row
    /// does not grow with the object's width.
    fn row_spans(&self, v: usize, width: usize) -> RowSpans {
        let (t0, s0) = self.row_start(v);
        let span = |lt: f64, ls: f64| {
            let (lo_t, hi_t) = solve_abs_le(self.ex[0], t0, lt);
            let (lo_s, hi_s) = solve_abs_le(self.ey[0], s0, ls);
            column_range(lo_t.max(lo_s), hi_t.min(hi_s), width)
        };
        let outer = span(self.a + self.h, self.b + self.h);
        let inner = span(self.a - self.h, self.b - self.h);
        // inner ⊆ outer by construction; clamp anyway so that rounding can
        // never produce overlapping or inverted ranges.
        let inner = if inner.start < inner.end {
            let start = inner.start.clamp(outer.start, outer.end);
            start..inner.end.clamp(start, outer.end)
        } else {
            outer.end..outer.end
        };
        RowSpans {
            t0,
            s0,
            outer,
            inner,
        }
    }

    /// Exact area of the pixel inside the rectangle: the pixel square
    /// clipped by the rectangle's four half-planes, in the rectangle's own
    /// coordinates (t, s).
    fn clip_coverage(&self, t0: f64, s0: f64, uf: f64) -> f64 {
        let t = t0 + self.ex[0] * uf;
        let s = s0 + self.ey[0] * uf;
        // Pixel corners (u ± ½, v ± ½) in (t, s): t, s are linear in (u, v)
        // with gradients e_x and e_y.
        let mut poly = [[0.0f64; 2]; 8];
        let mut n = 0;
        for (su, sv) in [(-0.5, -0.5), (0.5, -0.5), (0.5, 0.5), (-0.5, 0.5)] {
            poly[n] = [
                t + su * self.ex[0] + sv * self.ex[1],
                s + su * self.ey[0] + sv * self.ey[1],
            ];
            n += 1;
        }
        // A convex polygon clipped by a half-plane gains at most one
        // vertex: 4 + 4 = 8.
        for (axis, sign, limit) in [
            (0, 1.0, self.a),
            (0, -1.0, self.a),
            (1, 1.0, self.b),
            (1, -1.0, self.b),
        ] {
            let mut out = [[0.0f64; 2]; 8];
            let mut m = 0;
            for i in 0..n {
                let p = poly[i];
                let q = poly[(i + 1) % n];
                let dp = sign * p[axis] - limit;
                let dq = sign * q[axis] - limit;
                if dp <= 0.0 {
                    out[m] = p;
                    m += 1;
                }
                if (dp <= 0.0) != (dq <= 0.0) {
                    let k = dp / (dp - dq);
                    out[m] = [p[0] + k * (q[0] - p[0]), p[1] + k * (q[1] - p[1])];
                    m += 1;
                }
            }
            poly = out;
            n = m;
            if n == 0 {
                return 0.0;
            }
        }
        // (t, s) is a rotation (possibly with a reflection) of (u, v):
        // areas are preserved up to sign.
        let mut area2 = 0.0;
        for i in 0..n {
            let p = poly[i];
            let q = poly[(i + 1) % n];
            area2 += p[0] * q[1] - q[0] * p[1];
        }
        (0.5 * area2.abs()).min(1.0)
    }
}

/// Pixel indices i with lo ≤ i ≤ hi (floored/ceiled, clamped to the
/// frame), or None if the interval misses the frame.
fn index_range(lo: f64, hi: f64, n: usize) -> Option<(usize, usize)> {
    let last = n as f64 - 1.0;
    let lo = lo.floor().max(0.0);
    let hi = hi.ceil().min(last);
    if lo > hi || hi < 0.0 || lo > last {
        None
    } else {
        Some((lo as usize, hi as usize))
    }
}

/// One row's partition (see [`Footprint::row_spans`]), with the row
/// constants for [`Footprint::pixel`].
#[derive(Debug, Clone)]
struct RowSpans {
    t0: f64,
    s0: f64,
    outer: Range<usize>,
    inner: Range<usize>,
}

/// The u with |t0 + k·u| ≤ limit, as an interval (possibly empty or
/// unbounded).
fn solve_abs_le(k: f64, t0: f64, limit: f64) -> (f64, f64) {
    if limit < 0.0 {
        return (f64::INFINITY, f64::NEG_INFINITY);
    }
    if k.abs() < 1e-12 {
        return if t0.abs() <= limit {
            (f64::NEG_INFINITY, f64::INFINITY)
        } else {
            (f64::INFINITY, f64::NEG_INFINITY)
        };
    }
    let a = (-limit - t0) / k;
    let b = (limit - t0) / k;
    (a.min(b), a.max(b))
}

/// The integer columns in [lo, hi] ∩ [0, width), half-open.
fn column_range(lo: f64, hi: f64, width: usize) -> Range<usize> {
    let lo = lo.ceil().max(0.0);
    let hi = hi.floor().min(width as f64 - 1.0);
    if lo <= hi {
        lo as usize..hi as usize + 1
    } else {
        0..0
    }
}

/// The noise table and its two pre-quantised companions.
struct NoiseTables {
    /// σ · N(0, 1), grey levels. (Arrays, not slices: a 16-bit index
    /// then needs no bounds check.)
    levels: Box<[f32; NOISE_TABLE_LEN]>,
    /// Quantised background + noise: the common case, one lookup.
    background: Box<[u8; NOISE_TABLE_LEN]>,
    /// Quantised object + noise.
    object: Box<[u8; NOISE_TABLE_LEN]>,
}

impl NoiseTables {
    fn new(std: f64, background: f32, object: f32) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(NOISE_TABLE_SEED);
        let half = NOISE_TABLE_LEN / 2;
        let mut z = Vec::with_capacity(NOISE_TABLE_LEN);
        for _ in 0..half {
            let x: f64 = StandardNormal.sample(&mut rng);
            z.push(x);
            z.push(-x);
        }
        // Zero mean by the pairs; unit variance by rescaling.
        let var = z.iter().map(|x| x * x).sum::<f64>() / z.len() as f64;
        let k = std / var.sqrt();
        let levels: Vec<f32> = z.iter().map(|x| (x * k) as f32).collect();
        let background: Vec<u8> = levels.iter().map(|&n| quantise(background + n)).collect();
        let object: Vec<u8> = levels.iter().map(|&n| quantise(object + n)).collect();
        let full = "the noise table has NOISE_TABLE_LEN entries";
        Self {
            levels: levels.into_boxed_slice().try_into().expect(full),
            background: background.into_boxed_slice().try_into().expect(full),
            object: object.into_boxed_slice().try_into().expect(full),
        }
    }
}

/// Round half up and saturate to 0..=255 (`as` saturates, NaN → 0).
#[inline]
fn quantise(level: f32) -> u8 {
    (level + 0.5) as u8
}

/// Fixed-point coverage 1.0 for the blur: integer sums are exact, so a
/// running box sum does not drift, and 2⁻¹⁶ is far below a grey level.
const COVERAGE_ONE: u32 = 1 << 16;

/// Scratch for the blur, allocated once: fixed-point coverage of the
/// region, the horizontal pass, the vertical running sums.
struct BlurScratch {
    coverage: Vec<u32>,
    tmp: Vec<u32>,
    sums: Vec<u32>,
}

/// Renders frames of one [`ImageConfig`]. Allocates its tables and
/// scratch once in [`new`](Self::new); [`render`](Self::render) allocates
/// nothing.
pub struct Renderer {
    config: ImageConfig,
    camera: CameraModel,
    noise: Option<NoiseTables>,
    /// One row of noise bytes (two per pixel: a 16-bit table index).
    noise_row: Vec<u8>,
    blur: Option<BlurScratch>,
}

impl fmt::Debug for Renderer {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Renderer")
            .field("config", &self.config)
            .finish_non_exhaustive()
    }
}

impl Renderer {
    /// A renderer for `config`, refused with the offending field if
    /// [`ImageConfig::validate`] refuses it.
    pub fn new(config: ImageConfig) -> Result<Self, ConfigError> {
        config.validate()?;
        let noise = (config.noise_std > 0.0).then(|| {
            NoiseTables::new(
                config.noise_std,
                f32::from(config.background_level),
                f32::from(config.object_level),
            )
        });
        let noise_row = if noise.is_some() {
            vec![0; 2 * config.width]
        } else {
            Vec::new()
        };
        let blur = (config.blur_radius > 0).then(|| {
            let n = config.frame_len();
            BlurScratch {
                coverage: vec![0; n],
                tmp: vec![0; n],
                sums: vec![0; config.width],
            }
        });
        Ok(Self {
            config,
            camera: config.camera(),
            noise,
            noise_row,
            blur,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &ImageConfig {
        &self.config
    }

    /// The camera geometry.
    pub fn camera(&self) -> &CameraModel {
        &self.camera
    }

    /// Bytes of one frame, width · height.
    pub fn frame_len(&self) -> usize {
        self.config.frame_len()
    }

    /// Renders frame number `seq` of the object at `pose` = [x_o (m), y_o
    /// (m), θ_o (rad)] into `buf` (width · height bytes, row-major, row 0
    /// at the top). `seq` selects the noise (see the module
    /// documentation) and is otherwise unused.
    ///
    /// Takes `&mut self` for the scratch rows only; the output depends on
    /// (config, seq, pose) and nothing else. An object partly or wholly
    /// outside the frame is simply clipped.
    ///
    /// Cost: about 0.05 ms per sharp 640 × 480 frame, 0.5 ms with noise,
    /// 0.75 ms with noise and blur (release; see the module documentation).
    ///
    /// # Errors
    /// [`ImageError::BufferSize`] if `buf.len()` ≠ width · height;
    /// [`ImageError::NonFinitePose`] for a NaN or infinite pose. `buf` is
    /// untouched then.
    pub fn render(&mut self, seq: u64, pose: [f64; 3], buf: &mut [u8]) -> Result<(), ImageError> {
        let expected = self.config.frame_len();
        if buf.len() != expected {
            return Err(ImageError::BufferSize {
                expected,
                actual: buf.len(),
            });
        }
        if !pose.iter().all(|p| p.is_finite()) {
            return Err(ImageError::NonFinitePose(pose));
        }
        let fp = Footprint::new(&self.camera, &self.config, pose);
        let mut rng = self.noise.as_ref().map(|_| {
            let mut rng = ChaCha8Rng::seed_from_u64(self.config.seed);
            rng.set_stream(seq);
            rng
        });
        let writer = Writer {
            background: self.config.background_level,
            object: self.config.object_level,
            background_f: f32::from(self.config.background_level),
            contrast: f32::from(self.config.object_level) - f32::from(self.config.background_level),
            tables: self.noise.as_ref(),
        };
        let width = self.config.width;
        let noise_row = &mut self.noise_row[..];
        let rows = fp.rows.map_or(0..0, |(r0, r1)| r0..r1 + 1);
        match self.blur.as_mut() {
            None => {
                for (v, row) in buf.chunks_exact_mut(width).enumerate() {
                    let noise = next_noise(&mut rng, noise_row);
                    if rows.contains(&v) {
                        let s = fp.row_spans(v, width);
                        let (o, i) = (s.outer.clone(), s.inner.clone());
                        let segments = [
                            (0..o.start, Segment::Background),
                            (o.start..i.start, Segment::Edge),
                            (i.clone(), Segment::Object),
                            (i.end..o.end, Segment::Edge),
                            (o.end..width, Segment::Background),
                        ];
                        writer.row(row, noise, &segments, |u| fp.pixel(u, s.t0, s.s0));
                    } else {
                        writer.background_row(row, noise);
                    }
                }
            }
            Some(scratch) => {
                let r = self.config.blur_radius;
                let region = match (fp.rows, fp.cols) {
                    (Some((r0, r1)), Some((c0, c1))) => Some((
                        r0.saturating_sub(r),
                        (r1 + r).min(self.config.height - 1),
                        c0.saturating_sub(r),
                        (c1 + r).min(width - 1),
                    )),
                    _ => None,
                };
                let Some((r0, r1, c0, c1)) = region else {
                    for row in buf.chunks_exact_mut(width) {
                        writer.background_row(row, next_noise(&mut rng, noise_row));
                    }
                    return Ok(());
                };
                let (rw, rh) = (c1 - c0 + 1, r1 - r0 + 1);
                blur_coverage(&fp, scratch, (r0, c0, rw, rh), r, width);
                let full = (2 * r as u32 + 1).pow(2) * COVERAGE_ONE;
                let inv_full = 1.0 / full as f32;
                let cov = &scratch.coverage;
                let segments = [
                    (0..c0, Segment::Background),
                    (c0..c1 + 1, Segment::Edge),
                    (c1 + 1..width, Segment::Background),
                ];
                for (v, row) in buf.chunks_exact_mut(width).enumerate() {
                    let noise = next_noise(&mut rng, noise_row);
                    if (r0..=r1).contains(&v) {
                        let line = &cov[(v - r0) * rw..(v - r0 + 1) * rw];
                        writer.row(row, noise, &segments, |u| match line[u - c0] {
                            0 => Px::Background,
                            c if c >= full => Px::Object,
                            c => Px::Partial(c as f32 * inv_full),
                        });
                    } else {
                        writer.background_row(row, noise);
                    }
                }
            }
        }
        Ok(())
    }
}

/// Fixed-point coverage of the region (r0, c0, rw, rh) into
/// `scratch.coverage` (dense, rw · rh), then a separable box blur of
/// radius r: horizontal running sums into `tmp`, vertical running sums of
/// rows back into `coverage` (unnormalised: the caller divides by
/// (2r + 1)² · [`COVERAGE_ONE`]). The region is the bounding box grown by
/// r, so zero padding at its border is exact inside the frame.
fn blur_coverage(
    fp: &Footprint,
    scratch: &mut BlurScratch,
    (r0, c0, rw, rh): (usize, usize, usize, usize),
    r: usize,
    width: usize,
) {
    let n = rw * rh;
    let cov = &mut scratch.coverage[..n];
    for (j, line) in cov.chunks_exact_mut(rw).enumerate() {
        let s = fp.row_spans(r0 + j, width);
        // Spans are frame columns; the line starts at column c0.
        let clip =
            |x: &Range<usize>| x.start.clamp(c0, c0 + rw) - c0..x.end.clamp(c0, c0 + rw) - c0;
        let (o, i) = (clip(&s.outer), clip(&s.inner));
        line[..o.start].fill(0);
        line[i.clone()].fill(COVERAGE_ONE);
        line[o.end..].fill(0);
        for k in (o.start..i.start).chain(i.end..o.end) {
            line[k] = match fp.pixel(c0 + k, s.t0, s.s0) {
                Px::Background => 0,
                Px::Object => COVERAGE_ONE,
                Px::Partial(c) => (c * COVERAGE_ONE as f32 + 0.5) as u32,
            };
        }
    }
    // Horizontal: running sum over [i − r, i + r] ∩ [0, rw).
    let tmp = &mut scratch.tmp[..n];
    for (src, dst) in cov.chunks_exact(rw).zip(tmp.chunks_exact_mut(rw)) {
        let mut sum: u32 = src[..(r + 1).min(rw)].iter().sum();
        for (i, d) in dst.iter_mut().enumerate() {
            *d = sum;
            if let Some(&x) = src.get(i + r + 1) {
                sum += x;
            }
            if i >= r {
                sum -= src[i - r];
            }
        }
    }
    // Vertical: a running sum of whole rows (element-wise, vectorisable).
    let sums = &mut scratch.sums[..rw];
    sums.fill(0);
    for row in tmp.chunks_exact(rw).take(r + 1) {
        for (s, &x) in sums.iter_mut().zip(row) {
            *s += x;
        }
    }
    for j in 0..rh {
        cov[j * rw..(j + 1) * rw].copy_from_slice(sums);
        if j + r + 1 < rh {
            let add = &tmp[(j + r + 1) * rw..(j + r + 2) * rw];
            for (s, &x) in sums.iter_mut().zip(add) {
                *s += x;
            }
        }
        if j >= r {
            let sub = &tmp[(j - r) * rw..(j - r + 1) * rw];
            for (s, &x) in sums.iter_mut().zip(sub) {
                *s -= x;
            }
        }
    }
}

/// The next row of noise bytes, if there is noise. Every row draws its
/// noise, in raster order, whatever it shows.
fn next_noise<'b>(rng: &mut Option<ChaCha8Rng>, row: &'b mut [u8]) -> Option<&'b [u8]> {
    rng.as_mut().map(|rng| {
        rng.fill_bytes(row);
        &row[..]
    })
}

/// What a run of pixels in a row shows.
#[derive(Debug, Clone, Copy)]
enum Segment {
    Background,
    Object,
    /// Ask the pixel closure.
    Edge,
}

/// Grey levels and noise: turns pixel contents into bytes, one row at a
/// time. With noise, pixel u of the row uses the 16-bit table index in
/// bytes 2u, 2u + 1 of the row's noise, whatever it shows, so that a
/// pixel's noise does not depend on the pose.
struct Writer<'a> {
    background: u8,
    object: u8,
    background_f: f32,
    contrast: f32,
    tables: Option<&'a NoiseTables>,
}

#[inline]
fn noise_index(b: &[u8]) -> usize {
    usize::from(u16::from_le_bytes([b[0], b[1]]))
}

impl Writer<'_> {
    fn background_row(&self, row: &mut [u8], noise: Option<&[u8]>) {
        self.row(row, noise, &[(0..row.len(), Segment::Background)], |_| {
            Px::Background
        });
    }

    /// Writes `row` from `segments`, which must tile it in order.
    #[inline]
    fn row(
        &self,
        row: &mut [u8],
        noise: Option<&[u8]>,
        segments: &[(Range<usize>, Segment)],
        mut px: impl FnMut(usize) -> Px,
    ) {
        for (span, kind) in segments {
            let span = span.start..span.end.max(span.start);
            let out = &mut row[span.clone()];
            match (self.tables, noise) {
                (Some(t), Some(noise)) => {
                    let idx = noise[2 * span.start..2 * span.end].chunks_exact(2);
                    match kind {
                        Segment::Background => {
                            for (x, b) in out.iter_mut().zip(idx) {
                                *x = t.background[noise_index(b)];
                            }
                        }
                        Segment::Object => {
                            for (x, b) in out.iter_mut().zip(idx) {
                                *x = t.object[noise_index(b)];
                            }
                        }
                        Segment::Edge => {
                            for ((u, x), b) in span.clone().zip(out.iter_mut()).zip(idx) {
                                let i = noise_index(b);
                                *x = match px(u) {
                                    Px::Background => t.background[i],
                                    Px::Object => t.object[i],
                                    Px::Partial(c) => quantise(
                                        self.background_f + c * self.contrast + t.levels[i],
                                    ),
                                };
                            }
                        }
                    }
                }
                _ => match kind {
                    Segment::Background => out.fill(self.background),
                    Segment::Object => out.fill(self.object),
                    Segment::Edge => {
                        for (u, x) in span.clone().zip(out.iter_mut()) {
                            *x = match px(u) {
                                Px::Background => self.background,
                                Px::Object => self.object,
                                Px::Partial(c) => quantise(self.background_f + c * self.contrast),
                            };
                        }
                    }
                },
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn render(config: ImageConfig, seq: u64, pose: [f64; 3]) -> Vec<u8> {
        let mut r = Renderer::new(config).unwrap();
        let mut buf = vec![0u8; r.frame_len()];
        r.render(seq, pose, &mut buf).unwrap();
        buf
    }

    fn nominal(theta_deg: f64) -> [f64; 3] {
        [
            NOMINAL_OBJECT_CENTRE_M[0],
            NOMINAL_OBJECT_CENTRE_M[1],
            theta_deg.to_radians(),
        ]
    }

    /// Foreground weight (I − bg)/(obj − bg), unclamped.
    fn weight(c: &ImageConfig, p: u8) -> f64 {
        (f64::from(p) - f64::from(c.background_level))
            / (f64::from(c.object_level) - f64::from(c.background_level))
    }

    #[test]
    fn rows_go_down_while_y_goes_up() {
        let cam = ImageConfig::default().camera();
        assert_eq!(cam.world_to_pixel(NOMINAL_OBJECT_CENTRE_M), [319.5, 239.5]);
        let up = cam.world_to_pixel([0.0054, 0.094 + 0.001]);
        let right = cam.world_to_pixel([0.0054 + 0.001, 0.094]);
        assert!((up[1] - (239.5 - 4.0)).abs() < 1e-9 && up[0] == 319.5);
        assert!((right[0] - (319.5 + 4.0)).abs() < 1e-9 && right[1] == 239.5);
        for p in [[0.0, 0.0], [0.013, 0.08], [-0.02, 0.11]] {
            let q = cam.pixel_to_world(cam.world_to_pixel(p));
            assert!((q[0] - p[0]).abs() < 1e-15 && (q[1] - p[1]).abs() < 1e-15);
        }
    }

    #[test]
    fn edge_coverage_is_the_exact_clipped_area() {
        // A huge rectangle whose one edge crosses the pixel: the closed
        // form and the polygon clip must agree to rounding.
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for _ in 0..2000 {
            let theta: f64 = (rand::RngExt::random::<f64>(&mut rng) - 0.5) * 3.0;
            let d: f64 = (rand::RngExt::random::<f64>(&mut rng) - 0.5) * 2.0;
            let (ex, ey) = CameraModel::object_axes_px(theta);
            let a = 1000.0;
            // Pixel centre at t = a − d (edge at distance d), s = 0.
            let fp = Footprint {
                c: [0.0, 0.0],
                ex,
                ey,
                a,
                b: 1e6,
                edge: EdgeCdf::new(ex),
                h: EdgeCdf::new(ex).outer,
                cols: None,
                rows: None,
            };
            // Put the pixel centre at p = (a − d)·e_x, so t0 at u = 0 is a − d.
            let t0 = a - d;
            let closed = fp.edge.cdf(d);
            let clipped = fp.clip_coverage(t0, 0.0, 0.0);
            assert!(
                (closed - clipped).abs() < 1e-9,
                "θ {theta} d {d}: {closed} vs {clipped}"
            );
        }
    }

    #[test]
    fn coverage_sums_to_the_object_area_and_centre() {
        let c = ImageConfig::default();
        for theta in [0.0, 3.7, -11.0, 20.0, 45.0] {
            let buf = render(c, 0, nominal(theta));
            let (mut m, mut mu, mut mv) = (0.0, 0.0, 0.0);
            for (i, &p) in buf.iter().enumerate() {
                let w = weight(&c, p);
                m += w;
                mu += w * (i % c.width) as f64;
                mv += w * (i / c.width) as f64;
            }
            let area = c.object_width_m * c.object_height_m / c.pixel_size_m.powi(2);
            assert!((m - area).abs() < 1.0, "θ {theta}: {m} vs {area}");
            assert!((mu / m - 319.5).abs() < 0.01 && (mv / m - 239.5).abs() < 0.01);
        }
    }

    #[test]
    fn positive_theta_turns_the_object_clockwise_on_screen() {
        let c = ImageConfig::default();
        let cam = c.camera();
        let theta = 10f64.to_radians();
        let buf = render(c, 0, nominal(10.0));
        // The model's e_y = (sin θ, cos θ): a point near the top end of
        // the object, 0.45 H_o up its long axis, and one near the right
        // end of e_x = (cos θ, −sin θ), must be object pixels.
        let o = NOMINAL_OBJECT_CENTRE_M;
        for (dir, len) in [
            ([theta.sin(), theta.cos()], c.object_height_m),
            ([theta.cos(), -theta.sin()], c.object_width_m),
        ] {
            let p = [o[0] + 0.45 * len * dir[0], o[1] + 0.45 * len * dir[1]];
            let [u, v] = cam.world_to_pixel(p);
            let (u, v) = (u.round() as usize, v.round() as usize);
            assert_eq!(buf[v * c.width + u], c.object_level, "at {p:?}");
        }
        // Screen: 100.5 rows above the centre the object's chord (between
        // its long sides) is centred right of the centre column, 100 rows
        // below it left: the top end moved right, clockwise on screen.
        let chord_centre = |v: usize| {
            let row = &buf[v * c.width..(v + 1) * c.width];
            let (m, mu) = row.iter().enumerate().fold((0.0, 0.0), |(m, mu), (u, &p)| {
                let w = weight(&c, p);
                (m + w, mu + w * u as f64)
            });
            mu / m
        };
        // Rows 139 and 340 are 100.5 rows from the centre row 239.5.
        let shift = 100.5 * theta.tan();
        let (top, bottom) = (chord_centre(139), chord_centre(340));
        assert!(
            shift > 17.0 && (top - (319.5 + shift)).abs() < 0.01,
            "{top}"
        );
        assert!((bottom - (319.5 - shift)).abs() < 0.01, "{bottom}");
    }

    #[test]
    fn noise_is_seeded_per_frame_and_has_the_configured_spread() {
        let c = ImageConfig {
            noise_std: 5.0,
            seed: 42,
            ..ImageConfig::default()
        };
        let pose = nominal(4.0);
        let a = render(c, 3, pose);
        assert_eq!(a, render(c, 3, pose), "same (seed, seq): same frame");
        // Rendering other frames first changes nothing.
        let mut r = Renderer::new(c).unwrap();
        let mut b = vec![0u8; r.frame_len()];
        r.render(0, nominal(-9.0), &mut b).unwrap();
        r.render(3, pose, &mut b).unwrap();
        assert_eq!(a, b);
        assert_ne!(a, render(c, 4, pose), "another frame, other noise");
        assert_ne!(
            a,
            render(ImageConfig { seed: 43, ..c }, 3, pose),
            "another seed, other noise"
        );
        // The first 40 rows are background: mean 40, std 5.
        let bg = &a[..40 * c.width];
        let n = bg.len() as f64;
        let mean = bg.iter().map(|&p| f64::from(p)).sum::<f64>() / n;
        let var = bg
            .iter()
            .map(|&p| (f64::from(p) - mean).powi(2))
            .sum::<f64>()
            / n;
        assert!((mean - 40.0).abs() < 0.05, "mean {mean}");
        // Quantisation adds 1/12 to the variance.
        assert!((var - 25.0 - 1.0 / 12.0).abs() < 0.5, "std {}", var.sqrt());
    }

    #[test]
    fn blur_keeps_the_mass_and_spreads_the_edge() {
        let c = ImageConfig::default();
        let sharp = render(c, 0, nominal(6.0));
        let blurred = render(
            ImageConfig {
                blur_radius: 2,
                ..c
            },
            0,
            nominal(6.0),
        );
        let mass = |b: &[u8]| b.iter().map(|&p| weight(&c, p)).sum::<f64>();
        assert!((mass(&sharp) - mass(&blurred)).abs() < 1.0);
        let partial = |b: &[u8]| {
            b.iter()
                .filter(|&&p| p != c.background_level && p != c.object_level)
                .count()
        };
        assert!(partial(&blurred) > 3 * partial(&sharp));
    }

    #[test]
    fn bad_buffers_poses_and_configs_are_errors_not_panics() {
        let mut r = Renderer::new(ImageConfig::default()).unwrap();
        let mut small = vec![0u8; 640 * 479];
        assert_eq!(
            r.render(0, nominal(0.0), &mut small),
            Err(ImageError::BufferSize {
                expected: 307_200,
                actual: 306_560
            })
        );
        assert!(small.iter().all(|&p| p == 0), "buffer untouched");
        let mut buf = vec![0u8; 307_200];
        assert!(matches!(
            r.render(0, [f64::NAN, 0.0, 0.0], &mut buf),
            Err(ImageError::NonFinitePose(_))
        ));
        // Off-frame: all background, no panic.
        r.render(0, [5.0, -3.0, 0.1], &mut buf).unwrap();
        assert!(buf.iter().all(|&p| p == 40));
        let bad = |c: ImageConfig| Renderer::new(c).unwrap_err().field;
        let d = ImageConfig::default();
        assert_eq!(bad(ImageConfig { width: 0, ..d }), "width");
        assert_eq!(
            bad(ImageConfig {
                pixel_size_m: 0.0,
                ..d
            }),
            "pixel_size_m"
        );
        assert_eq!(
            bad(ImageConfig {
                object_level: 40,
                ..d
            }),
            "object_level"
        );
        assert_eq!(
            bad(ImageConfig {
                noise_std: -1.0,
                ..d
            }),
            "noise_std"
        );
        assert_eq!(
            bad(ImageConfig {
                blur_radius: 65,
                ..d
            }),
            "blur_radius"
        );
        assert_eq!(
            bad(ImageConfig {
                look_at_m: [f64::INFINITY, 0.0],
                ..d
            }),
            "look_at_m"
        );
    }

    /// Timing, not a test: `CARGO_TARGET_DIR=... cargo test -p vision-sim
    /// --release -- --ignored --nocapture bench_render_and_estimate`.
    #[test]
    #[ignore = "timing only; run with --release --ignored --nocapture"]
    fn bench_render_and_estimate() {
        use crate::estimator::{estimate_orientation, EstimatorConfig};
        use std::time::Instant;
        let cases = [
            ("sharp", ImageConfig::default()),
            (
                "noise 5",
                ImageConfig {
                    noise_std: 5.0,
                    ..ImageConfig::default()
                },
            ),
            (
                "noise 5 + blur 2",
                ImageConfig {
                    noise_std: 5.0,
                    blur_radius: 2,
                    ..ImageConfig::default()
                },
            ),
        ];
        for (name, c) in cases {
            let mut r = Renderer::new(c).unwrap();
            let est = EstimatorConfig::for_image(&c);
            let mut buf = vec![0u8; r.frame_len()];
            let n = 500u32;
            let mut best_r = f64::MAX;
            let mut best_e = f64::MAX;
            let (mut tot_r, mut tot_e) = (0.0, 0.0);
            let mut sink = 0.0;
            for k in 0..n {
                let pose = nominal(7.3 + 1e-3 * f64::from(k));
                let t = Instant::now();
                r.render(u64::from(k), pose, &mut buf).unwrap();
                let dr = t.elapsed().as_secs_f64();
                let t = Instant::now();
                let e = estimate_orientation(&buf, c.width, c.height, &est).unwrap();
                let de = t.elapsed().as_secs_f64();
                sink += e.map_or(0.0, |e| e.theta_rad);
                best_r = best_r.min(dr);
                best_e = best_e.min(de);
                tot_r += dr;
                tot_e += de;
            }
            println!(
                "{name:>18}: render mean {:.1} µs (best {:.1}), estimate mean {:.1} µs (best {:.1})  [{sink:.3}]",
                tot_r / f64::from(n) * 1e6,
                best_r * 1e6,
                tot_e / f64::from(n) * 1e6,
                best_e * 1e6
            );
        }
    }
}

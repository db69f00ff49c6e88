//! The orientation estimator: θ_o from the image moments of the object.
//!
//! # Method
//!
//! A rectangle's second central moments are those of its two sides: along
//! a side of length L the variance is L²/12. So the principal axes of the
//! object's intensity distribution are its axes, and the angle of the
//! axes is θ_o (mod 180°), with no model fitting and no edge detection.
//!
//! 1. **Coarse**: binary moments of the pixels beyond the mid grey level,
//!    over the whole frame (integer sums, branch-free). They locate the
//!    object (centroid, axes, side lengths √(12 λ)) to a fraction of a
//!    degree, and detect an empty frame, or an object cut by the frame
//!    border, for which the moments are not the rectangle's.
//! 2. **Fine** (twice): intensity-weighted moments, with the foreground
//!    weight w = (I − background)/(object − background) clamped to [0, 1],
//!    over a window: the coarse rectangle grown by `window_margin_px`. The
//!    weights of the edge pixels are their coverage (the renderer's
//!    anti-aliasing, or a real sensor's), which carries the sub-pixel edge
//!    position that a binary mask throws away: over a ±20° sweep it brings
//!    the error from 0.026° (binary) to 0.0007°. The window keeps the
//!    background's noise out: clamping at 0 turns zero-mean noise into a
//!    positive mass (σ/√(2π) per pixel) that, summed over the 240,000
//!    background pixels of a frame, would pull the axes towards the
//!    frame's own. Inside a window concentric with the object that mass is
//!    small and symmetric about the object's axes; a second fine pass
//!    re-centres the window on the fine estimate.
//!
//! A symmetric blur adds the same variance to both axes and no cross term,
//! so it leaves the angle unchanged (the window margin must cover it:
//! [`EstimatorConfig::for_image`] adds the blur radius).
//!
//! # Which axis, and the sign
//!
//! The moments give two perpendicular axes and which one is longer. The
//! known aspect ratio H_o / W_o (> 1 for the 51.7 × 80 mm object) says
//! whether the long one is e_y or e_x; without it a rectangle at θ and the
//! same rectangle at θ + 90° with sides swapped are indistinguishable.
//! In the image (u right, v down) e_x = (cos θ_o, sin θ_o) and e_y =
//! (sin θ_o, −cos θ_o) (see [`crate::image`]), so with central moments
//! μ20, μ11, μ02 and Δ = λ_long − λ_short > 0,
//!
//! - long axis e_y: μ02 − μ20 = Δ cos 2θ_o and −2 μ11 = Δ sin 2θ_o, so
//!   θ_o = ½ atan2(−2 μ11, μ02 − μ20);
//! - long axis e_x: θ_o = ½ atan2(2 μ11, μ20 − μ02).
//!
//! θ_o is returned in (−90°, 90°] (the rectangle has a half-turn symmetry);
//! the branch cut is at ±90°, far from the grasp's range, not at 0.
//!
//! # Cost (measured)
//!
//! About 0.2 ms per 640 × 480 frame (see [`estimate_orientation`]). No
//! allocation; the per-row sums are integers (exact, and vectorised).

use crate::image::{frame_len, ImageConfig, ImageError};
use crate::ConfigError;

/// What the estimator knows about the scene.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EstimatorConfig {
    /// Grey level of the background.
    pub background_level: u8,
    /// Grey level of the object; may be darker than the background.
    pub object_level: u8,
    /// The object's H_o / W_o (side along e_y over side along e_x): > 1
    /// means the long axis is e_y. Only which side of 1 it is matters to
    /// the angle; 1 is refused (a square's second moments are isotropic).
    pub aspect_ratio: f64,
    /// How far the fine window reaches beyond the coarse rectangle, px.
    /// It must cover the coarse estimate's error at the corners (≈ half-
    /// diagonal × angle error, a pixel or two) plus any blur radius.
    pub window_margin_px: f64,
    /// Fewer foreground pixels than this is an empty frame.
    pub min_area_px: f64,
}

impl EstimatorConfig {
    /// The estimator for frames rendered with `config`: its grey levels,
    /// its object's aspect ratio, a margin of 3 px plus the blur radius.
    pub fn for_image(config: &ImageConfig) -> Self {
        Self {
            background_level: config.background_level,
            object_level: config.object_level,
            aspect_ratio: config.object_height_m / config.object_width_m,
            window_margin_px: 3.0 + config.blur_radius as f64,
            min_area_px: 16.0,
        }
    }

    /// Checks every field.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.object_level == self.background_level {
            return Err(ConfigError::new(
                "object_level",
                self.object_level,
                "a grey level different from background_level",
            ));
        }
        if !(self.aspect_ratio.is_finite()
            && self.aspect_ratio > 0.0
            && (self.aspect_ratio - 1.0).abs() > 1e-9)
        {
            return Err(ConfigError::new(
                "aspect_ratio",
                self.aspect_ratio,
                "a finite number > 0 and != 1",
            ));
        }
        if !(self.window_margin_px.is_finite() && self.window_margin_px >= 0.0) {
            return Err(ConfigError::new(
                "window_margin_px",
                self.window_margin_px,
                "a finite number >= 0",
            ));
        }
        if !(self.min_area_px.is_finite() && self.min_area_px >= 0.0) {
            return Err(ConfigError::new(
                "min_area_px",
                self.min_area_px,
                "a finite number >= 0",
            ));
        }
        Ok(())
    }
}

/// The estimate from one frame, in image terms; [`crate::CameraModel`]
/// turns the centroid back into world coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OrientationEstimate {
    /// θ_o, rad, clockwise-positive as in the world (and on screen), in
    /// (−π/2, π/2].
    pub theta_rad: f64,
    /// Intensity-weighted centroid [u, v], pixels (column, row; pixel
    /// centres at integers).
    pub centroid_px: [f64; 2],
    /// Foreground mass Σ w, pixels²: the object's area in pixels.
    pub area_px: f64,
    /// Sides √(12 λ) along the estimated e_x and e_y, pixels (blur makes
    /// them slightly longer).
    pub sides_px: [f64; 2],
    /// Measured long side over short side, √(λ_long / λ_short): a check
    /// on the shape (occlusion or a wrong object changes it; the angle is
    /// not corrected for it).
    pub aspect_ratio: f64,
}

/// Moments about a reference point: mass, first and second sums.
#[derive(Debug, Clone, Copy, Default)]
struct Moments {
    m: f64,
    su: f64,
    sv: f64,
    suu: f64,
    suv: f64,
    svv: f64,
}

/// Centroid and covariance of the mass.
#[derive(Debug, Clone, Copy)]
struct Shape {
    c: [f64; 2],
    c20: f64,
    c11: f64,
    c02: f64,
    mass: f64,
}

impl Moments {
    fn shape(&self) -> Option<Shape> {
        if self.m.is_nan() || self.m <= 0.0 {
            return None;
        }
        let (mu, mv) = (self.su / self.m, self.sv / self.m);
        Some(Shape {
            c: [mu, mv],
            c20: self.suu / self.m - mu * mu,
            c11: self.suv / self.m - mu * mv,
            c02: self.svv / self.m - mv * mv,
            mass: self.m,
        })
    }
}

impl Shape {
    /// θ_o from the principal axes (see the module documentation), or
    /// None if the distribution is (numerically) isotropic.
    fn theta(&self, long_is_ey: bool) -> Option<f64> {
        let d = self.c02 - self.c20;
        let x = -2.0 * self.c11;
        let aniso = d.hypot(x);
        // NaN-safe: a NaN anisotropy is refused too.
        if aniso.is_nan() || aniso <= 1e-6 * (self.c20 + self.c02) {
            return None;
        }
        Some(if long_is_ey {
            0.5 * x.atan2(d)
        } else {
            0.5 * (-x).atan2(-d)
        })
    }

    /// Variance along the unit vector n.
    fn var_along(&self, n: [f64; 2]) -> f64 {
        n[0] * n[0] * self.c20 + 2.0 * n[0] * n[1] * self.c11 + n[1] * n[1] * self.c02
    }
}

/// Estimates θ_o from a Mono8 frame (`width` · `height` bytes, row-major,
/// row 0 at the top), as rendered by [`crate::Renderer`] or grabbed by a
/// camera with the same conventions.
///
/// Returns `Ok(None)` when the frame holds no usable object: fewer than
/// `min_area_px` foreground pixels (empty, or the object out of view),
/// foreground touching the frame border (a clipped object, or a saturated
/// frame: all object, all white), or an isotropic blob. That is a normal
/// outcome for a controller (no measurement this frame, as for a dropped
/// frame), hence not an error; an error is a wrong call.
///
/// Cost: about 0.2 ms per 640 × 480 frame (release, best 0.18–0.24 ms,
/// mean 0.25–0.29 ms on a shared 2-core VM; the full-frame coarse pass is
/// most of it). `bench_render_and_estimate` in `image.rs` measures it.
///
/// # Errors
/// [`ImageError::Dimensions`] for a zero or overflowing size,
/// [`ImageError::BufferSize`] if `buf.len()` ≠ width · height,
/// [`ImageError::Config`] if `config` fails [`EstimatorConfig::validate`].
pub fn estimate_orientation(
    buf: &[u8],
    width: usize,
    height: usize,
    config: &EstimatorConfig,
) -> Result<Option<OrientationEstimate>, ImageError> {
    config.validate().map_err(ImageError::Config)?;
    let expected = frame_len(width, height)?;
    if buf.len() != expected {
        return Err(ImageError::BufferSize {
            expected,
            actual: buf.len(),
        });
    }
    let long_is_ey = config.aspect_ratio > 1.0;

    let Some(coarse) = coarse_moments(buf, width, height, config) else {
        return Ok(None);
    };
    let Some(mut shape) = coarse.shape() else {
        return Ok(None);
    };
    let Some(mut theta) = shape.theta(long_is_ey) else {
        return Ok(None);
    };

    for _ in 0..2 {
        let fine = window_moments(buf, width, height, &shape, theta, config);
        let Some(s) = fine.shape() else {
            return Ok(None);
        };
        let Some(t) = s.theta(long_is_ey) else {
            return Ok(None);
        };
        shape = s;
        theta = t;
    }

    let (ex, ey) = crate::CameraModel::object_axes_px(theta);
    let (lx, ly) = (shape.var_along(ex), shape.var_along(ey));
    let (long, short) = if lx > ly { (lx, ly) } else { (ly, lx) };
    Ok(Some(OrientationEstimate {
        theta_rad: theta,
        centroid_px: shape.c,
        area_px: shape.mass,
        sides_px: [(12.0 * lx.max(0.0)).sqrt(), (12.0 * ly.max(0.0)).sqrt()],
        aspect_ratio: (long / short).sqrt(),
    }))
}

/// Columns per block of the integer row sums: with weights ≤ 255 and
/// offsets < 256 in a block, Σ w·u² < 255 · 256³/3 < 2³², so the inner
/// loops run on u32 lanes (which the compiler vectorises: integer sums
/// may be reordered, floating-point ones may not).
const BLOCK: usize = 256;

/// Σ w, Σ w·u, Σ w·u² of one block, u counted from the block's start.
#[inline]
fn block_sums(block: &[u8], weight: impl Fn(u8) -> u32) -> (u32, u32, u32) {
    let (mut n, mut s, mut ss) = (0u32, 0u32, 0u32);
    for (u, &p) in block.iter().enumerate() {
        let w = weight(p);
        let u = u as u32;
        n += w;
        s += w * u;
        ss += w * u * u;
    }
    (n, s, ss)
}

/// Adds the sums of `row` (columns lo.., row v) to `acc`, about the
/// point c. With `skip`, a block whose brightest (object-bright) pixel is
/// at most that level has zero weight and is skipped after a max scan,
/// which costs a tenth of the sums: most of a frame is background.
fn add_row(
    acc: &mut Moments,
    row: &[u8],
    (lo, v): (usize, usize),
    c: [f64; 2],
    weight: impl Fn(u8) -> u32 + Copy,
    skip: Option<Levels>,
) {
    let dv = v as f64 - c[1];
    let (mut m, mut s, mut ss) = (0.0, 0.0, 0.0);
    // Smaller blocks when skipping: more of them are pure background.
    let len = if skip.is_some() { BLOCK / 4 } else { BLOCK };
    for (k, block) in row.chunks(len).enumerate() {
        if let Some(l) = skip {
            let brightest = block.iter().fold(0u8, |m, &p| m.max(p ^ l.flip));
            if brightest <= l.threshold() {
                continue;
            }
        }
        let (n, bs, bss) = block_sums(block, weight);
        if n == 0 {
            continue;
        }
        let (n, bs, bss) = (f64::from(n), f64::from(bs), f64::from(bss));
        // Shift from the block's first column to c: exact in f64.
        let d = (lo + k * len) as f64 - c[0];
        m += n;
        s += bs + d * n;
        ss += bss + 2.0 * d * bs + d * d * n;
    }
    acc.m += m;
    acc.su += s;
    acc.suu += ss;
    acc.sv += m * dv;
    acc.suv += s * dv;
    acc.svv += m * dv * dv;
}

/// Object-bright grey levels: XOR with `flip` makes a dark object bright,
/// so that "more object" is always "larger".
#[derive(Debug, Clone, Copy)]
struct Levels {
    flip: u8,
    background: u8,
    contrast: u8,
}

impl Levels {
    fn new(config: &EstimatorConfig) -> Self {
        let flip = if config.object_level < config.background_level {
            0xFF
        } else {
            0
        };
        let background = config.background_level ^ flip;
        Self {
            flip,
            background,
            contrast: (config.object_level ^ flip) - background,
        }
    }

    /// The mid level, object-bright.
    fn threshold(self) -> u8 {
        self.background + self.contrast / 2
    }

    /// Foreground beyond the mid level: 1 or 0.
    #[inline]
    fn binary(self) -> impl Fn(u8) -> u32 + Copy {
        let threshold = self.threshold();
        move |p| u32::from((p ^ self.flip) > threshold)
    }

    /// (I − background) clamped to [0, contrast]: the foreground weight
    /// in units of 1/contrast.
    #[inline]
    fn weight(self) -> impl Fn(u8) -> u32 + Copy {
        move |p| {
            u32::from(
                (p ^ self.flip)
                    .saturating_sub(self.background)
                    .min(self.contrast),
            )
        }
    }
}

/// Pass 1: binary moments of the pixels beyond the mid grey level, over
/// the whole frame, about the origin; None for too few pixels or
/// foreground on the border.
fn coarse_moments(
    buf: &[u8],
    width: usize,
    height: usize,
    config: &EstimatorConfig,
) -> Option<Moments> {
    let levels = Levels::new(config);
    let fg = levels.binary();
    let mut acc = Moments::default();
    let mut border = false;
    for (v, row) in buf.chunks_exact(width).enumerate() {
        let before = acc.m;
        add_row(&mut acc, row, (0, v), [0.0, 0.0], fg, Some(levels));
        if acc.m > before {
            border |= v == 0 || v + 1 == height || fg(row[0]) == 1 || fg(row[width - 1]) == 1;
        }
    }
    if border || acc.m < config.min_area_px.max(1.0) {
        return None;
    }
    Some(acc)
}

/// Pass 2: intensity-weighted moments over the rectangle of `shape` at
/// `theta` (sides √(12 λ)) grown by the margin. Each row's part of the
/// window is an interval of columns, found analytically; sums are taken
/// about the window centre to keep the second moments well conditioned.
fn window_moments(
    buf: &[u8],
    width: usize,
    height: usize,
    shape: &Shape,
    theta: f64,
    config: &EstimatorConfig,
) -> Moments {
    let levels = Levels::new(config);
    let weight = levels.weight();
    let (ex, ey) = crate::CameraModel::object_axes_px(theta);
    let half_x = (3.0 * shape.var_along(ex).max(0.0)).sqrt() + config.window_margin_px;
    let half_y = (3.0 * shape.var_along(ey).max(0.0)).sqrt() + config.window_margin_px;
    let c = shape.c;
    let hv = half_x * ex[1].abs() + half_y * ey[1].abs();
    let v0 = (c[1] - hv).ceil().max(0.0);
    let v1 = (c[1] + hv).floor().min(height as f64 - 1.0);
    let mut acc = Moments::default();
    if v0.is_nan() || v1.is_nan() || v0 > v1 {
        return acc;
    }
    for v in v0 as usize..=v1 as usize {
        let dv = v as f64 - c[1];
        // |(u − c_u) n_u + dv n_v| ≤ half for n = e_x, e_y.
        let (mut lo, mut hi) = (f64::NEG_INFINITY, f64::INFINITY);
        for (n, half) in [(ex, half_x), (ey, half_y)] {
            let off = dv * n[1];
            if n[0].abs() < 1e-12 {
                if off.abs() > half {
                    lo = f64::INFINITY;
                }
            } else {
                let a = (-half - off) / n[0];
                let b = (half - off) / n[0];
                lo = lo.max(a.min(b));
                hi = hi.min(a.max(b));
            }
        }
        let lo = (c[0] + lo).ceil().max(0.0);
        let hi = (c[0] + hi).floor().min(width as f64 - 1.0);
        if lo.is_nan() || hi.is_nan() || lo > hi {
            continue;
        }
        let (lo, hi) = (lo as usize, hi as usize);
        add_row(
            &mut acc,
            &buf[v * width + lo..=v * width + hi],
            (lo, v),
            c,
            weight,
            None,
        );
    }
    // Weights were in grey levels; back to coverage units, and from
    // moments about c to moments about the origin.
    let k = 1.0 / f64::from(levels.contrast);
    let (m, su, sv) = (acc.m * k, acc.su * k, acc.sv * k);
    let (suu, suv, svv) = (acc.suu * k, acc.suv * k, acc.svv * k);
    Moments {
        m,
        su: su + m * c[0],
        sv: sv + m * c[1],
        suu: suu + 2.0 * c[0] * su + m * c[0] * c[0],
        suv: suv + c[0] * sv + c[1] * su + m * c[0] * c[1],
        svv: svv + 2.0 * c[1] * sv + m * c[1] * c[1],
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image::{ImageConfig, Renderer, NOMINAL_OBJECT_CENTRE_M};

    /// Renders and estimates one frame.
    fn run(
        r: &mut Renderer,
        buf: &mut [u8],
        seq: u64,
        pose: [f64; 3],
    ) -> Option<OrientationEstimate> {
        let c = *r.config();
        r.render(seq, pose, buf).unwrap();
        estimate_orientation(buf, c.width, c.height, &EstimatorConfig::for_image(&c)).unwrap()
    }

    /// Positions: the nominal centre and offsets of ±5 mm in x and ±3 mm in
    /// y (and a diagonal off-grid one), which keep the object in frame.
    fn positions() -> Vec<[f64; 2]> {
        let [x, y] = NOMINAL_OBJECT_CENTRE_M;
        vec![
            [x, y],
            [x + 0.005, y],
            [x - 0.005, y],
            [x, y + 0.003],
            [x, y - 0.003],
            [x + 0.00317, y - 0.00211],
        ]
    }

    /// θ from −20° to 20° in steps of `step_deg` (plus a shift so that the
    /// grid is not aligned with round numbers only).
    fn angles(step_deg: f64, shift_deg: f64) -> impl Iterator<Item = f64> {
        let n = (40.0 / step_deg).round() as i32;
        (0..=n).map(move |k| -20.0 + shift_deg + f64::from(k) * step_deg)
    }

    struct Sweep {
        max_theta_err_deg: f64,
        max_centroid_err_px: f64,
        frames: usize,
    }

    fn sweep(config: ImageConfig, step_deg: f64, shift_deg: f64) -> Sweep {
        let mut r = Renderer::new(config).unwrap();
        let cam = config.camera();
        let mut buf = vec![0u8; r.frame_len()];
        let mut out = Sweep {
            max_theta_err_deg: 0.0,
            max_centroid_err_px: 0.0,
            frames: 0,
        };
        for (i, p) in positions().into_iter().enumerate() {
            for (k, deg) in angles(step_deg, shift_deg).enumerate() {
                let pose = [p[0], p[1], deg.to_radians()];
                let seq = (i * 1000 + k) as u64;
                let e = run(&mut r, &mut buf, seq, pose)
                    .unwrap_or_else(|| panic!("no estimate at {pose:?}"));
                let err = (e.theta_rad.to_degrees() - deg).abs();
                out.max_theta_err_deg = out.max_theta_err_deg.max(err);
                let truth = cam.world_to_pixel(p);
                let ce = (e.centroid_px[0] - truth[0]).hypot(e.centroid_px[1] - truth[1]);
                out.max_centroid_err_px = out.max_centroid_err_px.max(ce);
                out.frames += 1;
            }
        }
        out
    }

    #[test]
    fn noise_free_frames_are_estimated_within_a_fifth_of_a_degree() {
        let s = sweep(ImageConfig::default(), 0.25, 0.0);
        let s2 = sweep(ImageConfig::default(), 1.0, 0.123);
        let max = s.max_theta_err_deg.max(s2.max_theta_err_deg);
        let cmax = s.max_centroid_err_px.max(s2.max_centroid_err_px);
        println!(
            "noise-free, {} frames: max |θ error| = {max:.5}°, max centroid error = {cmax:.4} px",
            s.frames + s2.frames
        );
        assert!(max < 0.2, "max θ error {max}°");
        assert!(cmax < 0.1, "max centroid error {cmax} px");
    }

    #[test]
    fn intensity_weights_beat_the_binary_mask() {
        // Why the intensity weights: the binary moments of the same frames
        // are an order of magnitude worse (still within 0.2° here: the
        // coarse pass is good enough to place the window, not to report).
        // Fails if the fine pass stops helping.
        let c = ImageConfig::default();
        let mut r = Renderer::new(c).unwrap();
        let est = EstimatorConfig::for_image(&c);
        let mut buf = vec![0u8; r.frame_len()];
        let (mut coarse_max, mut fine_max) = (0.0f64, 0.0f64);
        for deg in angles(0.5, 0.0) {
            let pose = [
                NOMINAL_OBJECT_CENTRE_M[0],
                NOMINAL_OBJECT_CENTRE_M[1],
                deg.to_radians(),
            ];
            r.render(0, pose, &mut buf).unwrap();
            let coarse = coarse_moments(&buf, c.width, c.height, &est)
                .and_then(|m| m.shape())
                .and_then(|s| s.theta(true))
                .unwrap();
            let fine = estimate_orientation(&buf, c.width, c.height, &est)
                .unwrap()
                .unwrap();
            coarse_max = coarse_max.max((coarse.to_degrees() - deg).abs());
            fine_max = fine_max.max((fine.theta_rad.to_degrees() - deg).abs());
        }
        println!("binary: {coarse_max:.4}°, intensity-weighted: {fine_max:.5}°");
        assert!(fine_max * 10.0 < coarse_max, "{fine_max} vs {coarse_max}");
    }

    #[test]
    fn positive_theta_gives_a_positive_estimate() {
        let mut r = Renderer::new(ImageConfig::default()).unwrap();
        let mut buf = vec![0u8; r.frame_len()];
        let [x, y] = NOMINAL_OBJECT_CENTRE_M;
        for deg in [0.05, 0.5, 3.0, 15.0] {
            let plus = run(&mut r, &mut buf, 0, [x, y, f64::to_radians(deg)]).unwrap();
            let minus = run(&mut r, &mut buf, 0, [x, y, f64::to_radians(-deg)]).unwrap();
            assert!(plus.theta_rad > 0.0 && minus.theta_rad < 0.0, "±{deg}°");
        }
        let zero = run(&mut r, &mut buf, 0, [x, y, 0.0]).unwrap();
        assert!(zero.theta_rad.abs() < 1e-6, "{}", zero.theta_rad);
    }

    #[test]
    fn centroid_maps_back_to_the_object_position() {
        let c = ImageConfig::default();
        let cam = c.camera();
        let mut r = Renderer::new(c).unwrap();
        let mut buf = vec![0u8; r.frame_len()];
        for p in positions() {
            let e = run(&mut r, &mut buf, 0, [p[0], p[1], 0.21]).unwrap();
            let q = cam.pixel_to_world(e.centroid_px);
            let err_px = (q[0] - p[0]).hypot(q[1] - p[1]) / c.pixel_size_m;
            assert!(err_px < 0.05, "{p:?}: {q:?}, {err_px} px");
            let area = c.object_width_m * c.object_height_m / c.pixel_size_m.powi(2);
            assert!((e.area_px - area).abs() < 1.0);
            assert!((e.aspect_ratio - 80.0 / 51.7).abs() < 1e-3);
            assert!((e.sides_px[0] - 206.8).abs() < 0.1 && (e.sides_px[1] - 320.0).abs() < 0.1);
        }
    }

    #[test]
    fn noise_keeps_the_error_bounded_and_reproducible() {
        let c = ImageConfig {
            noise_std: 5.0,
            seed: 2024,
            ..ImageConfig::default()
        };
        let s = sweep(c, 1.0, 0.0);
        println!(
            "noise σ = 5 levels, {} frames: max |θ error| = {:.5}°, max centroid error = {:.4} px",
            s.frames, s.max_theta_err_deg, s.max_centroid_err_px
        );
        assert!(s.max_theta_err_deg < 0.5, "{}", s.max_theta_err_deg);
        assert!(s.max_centroid_err_px < 0.5);
        // Same seed and frame: bit-identical estimate; another seed: not.
        let pose = [0.0061, 0.0925, 0.1];
        let mut a = Renderer::new(c).unwrap();
        let mut b = Renderer::new(c).unwrap();
        let mut other = Renderer::new(ImageConfig { seed: 2025, ..c }).unwrap();
        let mut buf = vec![0u8; a.frame_len()];
        let ea = run(&mut a, &mut buf, 17, pose).unwrap();
        run(&mut b, &mut buf, 3, pose).unwrap();
        let eb = run(&mut b, &mut buf, 17, pose).unwrap();
        let eo = run(&mut other, &mut buf, 17, pose).unwrap();
        assert_eq!(ea, eb);
        assert_ne!(ea.theta_rad, eo.theta_rad);
    }

    #[test]
    fn blur_does_not_bias_the_angle() {
        for radius in [1, 2, 4] {
            let c = ImageConfig {
                blur_radius: radius,
                ..ImageConfig::default()
            };
            let s = sweep(c, 2.0, 0.37);
            println!(
                "blur radius {radius}: max |θ error| = {:.5}°, centroid {:.4} px",
                s.max_theta_err_deg, s.max_centroid_err_px
            );
            assert!(s.max_theta_err_deg < 0.2, "radius {radius}");
            assert!(s.max_centroid_err_px < 0.1);
        }
        // And with noise on top.
        let c = ImageConfig {
            blur_radius: 2,
            noise_std: 5.0,
            ..ImageConfig::default()
        };
        let s = sweep(c, 4.0, 0.0);
        assert!(s.max_theta_err_deg < 0.5);
    }

    #[test]
    fn the_known_aspect_decides_which_axis_is_theta() {
        let c = ImageConfig::default();
        let mut r = Renderer::new(c).unwrap();
        let mut buf = vec![0u8; r.frame_len()];
        let [x, y] = NOMINAL_OBJECT_CENTRE_M;
        r.render(0, [x, y, 0.1], &mut buf).unwrap();
        let mut est = EstimatorConfig::for_image(&c);
        let right = estimate_orientation(&buf, 640, 480, &est).unwrap().unwrap();
        assert!((right.theta_rad - 0.1).abs() < 1e-4);
        // Told the sides the wrong way round, it reports the other axis.
        est.aspect_ratio = 1.0 / est.aspect_ratio;
        let wrong = estimate_orientation(&buf, 640, 480, &est).unwrap().unwrap();
        assert!((wrong.theta_rad - (0.1 - std::f64::consts::FRAC_PI_2)).abs() < 1e-4);
        // An object whose long side is W_o (along e_x), correctly told.
        let wide = ImageConfig {
            object_width_m: 0.080,
            object_height_m: 0.0517,
            ..c
        };
        let mut r = Renderer::new(wide).unwrap();
        for deg in [-12.0, 0.4, 9.0] {
            let e = run(&mut r, &mut buf, 0, [x, y, f64::to_radians(deg)]).unwrap();
            assert!((e.theta_rad.to_degrees() - deg).abs() < 0.01, "{deg}");
        }
    }

    #[test]
    fn other_frame_sizes_and_scales() {
        // Odd sizes (the noise row is 2·width bytes), a coarser scale.
        let c = ImageConfig {
            width: 321,
            height: 243,
            pixel_size_m: 0.5e-3,
            noise_std: 2.0,
            ..ImageConfig::default()
        };
        let mut r = Renderer::new(c).unwrap();
        let mut buf = vec![0u8; r.frame_len()];
        let [x, y] = NOMINAL_OBJECT_CENTRE_M;
        for deg in [-19.0, -4.4, 0.0, 8.8, 20.0] {
            let e = run(&mut r, &mut buf, 5, [x + 0.002, y, f64::to_radians(deg)]).unwrap();
            assert!((e.theta_rad.to_degrees() - deg).abs() < 0.2, "{deg}");
            let q = c.camera().pixel_to_world(e.centroid_px);
            assert!((q[0] - x - 0.002).abs() < 0.1 * c.pixel_size_m);
        }
    }

    #[test]
    fn a_dark_object_on_a_bright_background() {
        let c = ImageConfig {
            background_level: 230,
            object_level: 25,
            noise_std: 3.0,
            ..ImageConfig::default()
        };
        let mut r = Renderer::new(c).unwrap();
        let mut buf = vec![0u8; r.frame_len()];
        let [x, y] = NOMINAL_OBJECT_CENTRE_M;
        for deg in [-17.0, -2.5, 6.0, 19.0] {
            let e = run(&mut r, &mut buf, 1, [x, y, f64::to_radians(deg)]).unwrap();
            assert!((e.theta_rad.to_degrees() - deg).abs() < 0.2, "{deg}");
        }
    }

    #[test]
    fn empty_saturated_and_clipped_frames_give_none() {
        let est = EstimatorConfig::for_image(&ImageConfig::default());
        for level in [0u8, 40, 120, 200, 255] {
            let buf = vec![level; 640 * 480];
            assert_eq!(
                estimate_orientation(&buf, 640, 480, &est),
                Ok(None),
                "uniform {level}"
            );
        }
        // A few specks are not an object.
        let mut buf = vec![40u8; 640 * 480];
        buf[1000] = 255;
        buf[90_000] = 255;
        assert_eq!(estimate_orientation(&buf, 640, 480, &est), Ok(None));
        // The object half out of the frame: its moments are not the
        // rectangle's, so no estimate rather than a wrong one.
        let mut r = Renderer::new(ImageConfig::default()).unwrap();
        for pose in [[0.06, 0.094, 0.05], [0.0054, 0.05, 0.0], [0.0054, 0.2, 0.0]] {
            r.render(0, pose, &mut buf).unwrap();
            assert_eq!(estimate_orientation(&buf, 640, 480, &est), Ok(None));
        }
        // A square blob: no axis.
        buf.fill(40);
        for v in 200..260 {
            buf[v * 640 + 300..v * 640 + 360].fill(200);
        }
        assert_eq!(estimate_orientation(&buf, 640, 480, &est), Ok(None));
    }

    #[test]
    fn wrong_sizes_and_configs_are_errors_not_panics() {
        let est = EstimatorConfig::for_image(&ImageConfig::default());
        let buf = vec![40u8; 640 * 480];
        assert_eq!(
            estimate_orientation(&buf, 640, 481, &est),
            Err(ImageError::BufferSize {
                expected: 307_840,
                actual: 307_200
            })
        );
        assert_eq!(
            estimate_orientation(&buf, 0, 480, &est),
            Err(ImageError::Dimensions {
                width: 0,
                height: 480
            })
        );
        assert!(matches!(
            estimate_orientation(&buf, usize::MAX, 2, &est),
            Err(ImageError::Dimensions { .. })
        ));
        let bad = EstimatorConfig {
            aspect_ratio: 1.0,
            ..est
        };
        let e = estimate_orientation(&buf, 640, 480, &bad).unwrap_err();
        assert!(e.to_string().contains("aspect_ratio"), "{e}");
        let bad = EstimatorConfig {
            object_level: 40,
            ..est
        };
        assert!(matches!(
            estimate_orientation(&buf, 640, 480, &bad),
            Err(ImageError::Config(_))
        ));
    }
}

//! The region of interest Omega and the image feature y (paper section II.A, last paragraph,
//! and II.B).
//!
//! 1. The deepest `deep_fraction` (5 %) of the valid pixels of a depth map: every pixel whose
//!    value is at least the k-th largest value, k = ceil(fraction x valid pixels). Ties at the
//!    threshold are all included, so the region can exceed the fraction when many pixels share
//!    the threshold value.
//! 2. Omega = the largest 8-connected component of that set. Equal sizes are broken by the
//!    larger summed depth, then by the component nearest the previous feature, then by the
//!    first pixel in row-major order, so the choice is deterministic.
//! 3. p = Omega's centre of mass, in pixel coordinates (pixel centres at +0.5).
//!    If p does not lie inside Omega (a C-shaped or ring-shaped region, detected by the winding
//!    number of Omega's outer contour about p and by p's own pixel), p is moved to the pixel of
//!    Omega nearest to it, so the feature always sits on the lumen.
//! 4. A flat map (max - min below `min_contrast` of the range of valid values, or no valid
//!    pixels) has no lumen: the result is `None`.
//!
//! The continuity rule ([`RoiTracker`]) smooths p into the feature y:
//!
//! * wrap-around: when Omega wraps round the image centre (a ring or a C seen past a fold),
//!   its centre of mass falls in the hole; the winding-number test of step 3 detects it and p
//!   moves onto Omega, so y never points at the wall inside the ring;
//! * steps shorter than `jump_fraction` of the image width are low-pass filtered
//!   (y += alpha (p - y));
//! * a sudden jump (a longer step) is held back until it persists for `jump_confirm_frames`
//!   consecutive frames, each within `jump_fraction` of the previous candidate (so a jump that
//!   drifts still confirms), then y snaps to p; a single spurious frame, or candidates
//!   alternating between two far places, cannot throw the servo across the image;
//! * a frame without a lumen keeps y and drops any pending jump.

use serde::{Deserialize, Serialize};

use crate::depth::DepthMap;

/// Parameters of ROI extraction and tracking.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RoiParams {
    /// Fraction of valid pixels taken as the deep set. Paper: 0.05.
    pub deep_fraction: f64,
    /// Minimum relative contrast (max - threshold) / (max - min) for a lumen to count as found.
    pub min_contrast: f64,
    /// Low-pass gain alpha of the feature smoothing, in (0, 1].
    pub smoothing: f64,
    /// A step of p longer than this fraction of the image width counts as a jump.
    pub jump_fraction: f64,
    /// Consecutive frames a jump must persist before y follows it.
    pub jump_confirm_frames: u32,
    /// Desired feature point p_d as a fraction of (width, height); (0.5, 0.5) = image centre.
    pub desired: [f64; 2],
    /// The camera's round field of view, when its image has one (a real endoscope's black
    /// border): radius as a fraction of half the image's shorter side, centred on the image
    /// (1 = the circle touches the shorter sides). Pixels outside it are never ROI candidates
    /// nor part of the contrast test: there is no image there, whatever the depth source
    /// makes of the black. `None` (default): the whole image is seen. Set from the camera's
    /// `fov_mask_radius_frac` (scenario `[camera]`, robot `[camera]`).
    pub fov_mask_radius_frac: Option<f64>,
}

impl Default for RoiParams {
    fn default() -> Self {
        Self {
            deep_fraction: 0.05,
            min_contrast: 0.02,
            smoothing: 0.7,
            jump_fraction: 0.3,
            jump_confirm_frames: 3,
            desired: [0.5, 0.5],
            fov_mask_radius_frac: None,
        }
    }
}

impl RoiParams {
    /// Checks ranges; the message names the field.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.deep_fraction > 0.0 && self.deep_fraction < 1.0) {
            return Err(format!(
                "controller.roi.deep_fraction must be in (0, 1), got {}",
                self.deep_fraction
            ));
        }
        if !(self.smoothing > 0.0 && self.smoothing <= 1.0) {
            return Err(format!(
                "controller.roi.smoothing must be in (0, 1], got {}",
                self.smoothing
            ));
        }
        if self.jump_fraction.is_nan() || self.jump_fraction <= 0.0 {
            return Err("controller.roi.jump_fraction must be positive".into());
        }
        if !self.desired.iter().all(|d| (0.0..=1.0).contains(d)) {
            return Err("controller.roi.desired must be fractions in [0, 1]".into());
        }
        if !(self.min_contrast >= 0.0 && self.min_contrast < 1.0) {
            return Err("controller.roi.min_contrast must be in [0, 1)".into());
        }
        if let Some(f) = self.fov_mask_radius_frac {
            validate_fov_mask(f).map_err(|m| format!("controller.roi.fov_mask_radius_frac {m}"))?;
        }
        Ok(())
    }
}

pub use endotwin_hal::camera::{in_field_of_view, validate_fov_mask};

/// One extracted region of interest, in the depth map's pixels.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Roi {
    /// Width of the map the ROI was found in.
    pub width: u32,
    /// Height of the map the ROI was found in.
    pub height: u32,
    /// Row-major membership mask of Omega.
    pub mask: Vec<bool>,
    /// Pixels in Omega.
    pub area: usize,
    /// Pixels in the deep set (all components).
    pub deep_pixels: usize,
    /// Centre of mass p of Omega (after the inside rule), in pixels.
    pub centroid: [f64; 2],
    /// Outer contour of Omega as pixel-corner-free pixel centres, in order (Moore tracing).
    pub contour: Vec<[f64; 2]>,
    /// The depth threshold of the deep set.
    pub threshold: f32,
}

/// The deep-set threshold of step 1: the k-th largest finite value, k = ceil(fraction x finite
/// values), with the smallest and largest finite values. `None` when no value is finite.
pub fn deep_threshold(values: &[f32], fraction: f64) -> Option<(f32, f32, f32)> {
    let mut valid: Vec<f32> = values.iter().copied().filter(|v| v.is_finite()).collect();
    if valid.is_empty() {
        return None;
    }
    let k = ((fraction * valid.len() as f64 - 1e-9).ceil() as usize).clamp(1, valid.len());
    let (lo, hi) = valid
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &v| {
            (a.min(v), b.max(v))
        });
    let idx = valid.len() - k;
    let (_, thr, _) = valid.select_nth_unstable_by(idx, |a, b| a.total_cmp(b));
    Some((*thr, lo, hi))
}

/// The deep set of step 1 as a row-major mask (all its components), or `None` when no value
/// is finite.
pub fn deep_set(values: &[f32], fraction: f64) -> Option<Vec<bool>> {
    let (thr, _, _) = deep_threshold(values, fraction)?;
    Some(values.iter().map(|v| v.is_finite() && *v >= thr).collect())
}

/// Extracts Omega from a depth map. `prev` is the previous feature (pixels), used only to
/// break ties between equal components. Returns `None` when no lumen is visible (see the
/// module documentation).
pub fn extract(depth: &DepthMap, params: &RoiParams, prev: Option<[f64; 2]>) -> Option<Roi> {
    let (w, h) = (depth.width as usize, depth.height as usize);
    if w == 0 || h == 0 || depth.values.len() != w * h {
        return None;
    }
    // Outside the field of view there is no image: those pixels are not valid values.
    let masked: Vec<f32>;
    let values: &[f32] = match params.fov_mask_radius_frac {
        Some(frac) => {
            masked = depth
                .values
                .iter()
                .enumerate()
                .map(|(i, &v)| {
                    if in_field_of_view(i % w, i / w, w, h, frac) {
                        v
                    } else {
                        f32::NAN
                    }
                })
                .collect();
            &masked
        }
        None => &depth.values,
    };
    let (threshold, lo, hi) = deep_threshold(values, params.deep_fraction)?;
    let range = hi - lo;
    if range.is_nan()
        || range <= 0.0
        || ((hi - threshold) as f64) < 0.0
        || (((threshold - lo) / range) as f64) < params.min_contrast
    {
        return None;
    }
    let deep: Vec<bool> = values
        .iter()
        .map(|&v| v.is_finite() && v >= threshold)
        .collect();
    let deep_pixels = deep.iter().filter(|&&d| d).count();

    // Label 8-connected components with an explicit stack (no recursion).
    let mut label = vec![u32::MAX; w * h];
    let mut comps: Vec<(usize, f64, f64, f64, usize)> = Vec::new(); // (area, depth sum, sx, sy, first)
    let mut stack = Vec::new();
    for start in 0..w * h {
        if !deep[start] || label[start] != u32::MAX {
            continue;
        }
        let id = comps.len() as u32;
        let (mut area, mut dsum, mut sx, mut sy) = (0usize, 0f64, 0f64, 0f64);
        label[start] = id;
        stack.push(start);
        while let Some(i) = stack.pop() {
            let (x, y) = (i % w, i / w);
            area += 1;
            dsum += values[i] as f64;
            sx += x as f64 + 0.5;
            sy += y as f64 + 0.5;
            for dy in -1i64..=1 {
                for dx in -1i64..=1 {
                    let (nx, ny) = (x as i64 + dx, y as i64 + dy);
                    if (dx == 0 && dy == 0) || nx < 0 || ny < 0 || nx >= w as i64 || ny >= h as i64
                    {
                        continue;
                    }
                    let j = ny as usize * w + nx as usize;
                    if deep[j] && label[j] == u32::MAX {
                        label[j] = id;
                        stack.push(j);
                    }
                }
            }
        }
        comps.push((area, dsum, sx, sy, start));
    }
    let dist_prev = |c: &(usize, f64, f64, f64, usize)| match prev {
        Some(p) => {
            let (cx, cy) = (c.2 / c.0 as f64, c.3 / c.0 as f64);
            (cx - p[0]).hypot(cy - p[1])
        }
        None => 0.0,
    };
    let best = (0..comps.len()).min_by(|&a, &b| {
        let (ca, cb) = (&comps[a], &comps[b]);
        cb.0.cmp(&ca.0)
            .then(cb.1.total_cmp(&ca.1))
            .then(dist_prev(ca).total_cmp(&dist_prev(cb)))
            .then(ca.4.cmp(&cb.4))
    })?;
    let c = comps[best];
    let mask: Vec<bool> = label.iter().map(|&l| l == best as u32).collect();
    let mut centroid = [c.2 / c.0 as f64, c.3 / c.0 as f64];
    let contour = trace_contour(&mask, w, h, c.4);
    let (px, py) = (centroid[0].floor() as usize, centroid[1].floor() as usize);
    let inside_pixel = px < w && py < h && mask[py * w + px];
    if !inside_pixel || winding_number(&contour, centroid) == 0 {
        // Move p onto the nearest pixel of Omega.
        let mut best_d = f64::INFINITY;
        for (i, _) in mask.iter().enumerate().filter(|(_, &m)| m) {
            let (x, y) = ((i % w) as f64 + 0.5, (i / w) as f64 + 0.5);
            let d = (x - centroid[0]).hypot(y - centroid[1]);
            if d < best_d {
                best_d = d;
                centroid = [x, y];
            }
        }
    }
    Some(Roi {
        width: depth.width,
        height: depth.height,
        mask,
        area: c.0,
        deep_pixels,
        centroid,
        contour,
        threshold,
    })
}

/// Moore-neighbour tracing of the outer contour of the component containing `start`
/// (its first pixel in row-major order). Returns pixel centres in order.
fn trace_contour(mask: &[bool], w: usize, h: usize, start: usize) -> Vec<[f64; 2]> {
    const DIRS: [(i64, i64); 8] = [
        (1, 0),
        (1, 1),
        (0, 1),
        (-1, 1),
        (-1, 0),
        (-1, -1),
        (0, -1),
        (1, -1),
    ];
    let inside = |x: i64, y: i64| {
        x >= 0
            && y >= 0
            && (x as usize) < w
            && (y as usize) < h
            && mask[y as usize * w + x as usize]
    };
    let (sx, sy) = ((start % w) as i64, (start / w) as i64);
    let mut out = vec![[sx as f64 + 0.5, sy as f64 + 0.5]];
    let (mut x, mut y) = (sx, sy);
    // The start pixel is the first in row-major order, so its W, NW, N and NE neighbours are
    // outside: pretend we arrived moving east, so the clockwise search starts at N.
    let mut dir = 0usize;
    let limit = 4 * w * h + 8;
    for _ in 0..limit {
        let mut found = false;
        for t in 0..8 {
            let d = (dir + 6 + t) % 8; // start from the back-left neighbour
            let (nx, ny) = (x + DIRS[d].0, y + DIRS[d].1);
            if inside(nx, ny) {
                x = nx;
                y = ny;
                dir = d;
                found = true;
                break;
            }
        }
        if !found || (x == sx && y == sy) {
            break;
        }
        out.push([x as f64 + 0.5, y as f64 + 0.5]);
    }
    out
}

/// Winding number of a closed polygon about a point (0 = outside).
fn winding_number(poly: &[[f64; 2]], p: [f64; 2]) -> i32 {
    if poly.len() < 3 {
        // A point or a segment: p is "inside" only if it coincides with a vertex.
        return poly
            .iter()
            .any(|q| (q[0] - p[0]).abs() < 0.5 && (q[1] - p[1]).abs() < 0.5) as i32;
    }
    let mut wn = 0;
    for i in 0..poly.len() {
        let (a, b) = (poly[i], poly[(i + 1) % poly.len()]);
        let cross = (b[0] - a[0]) * (p[1] - a[1]) - (p[0] - a[0]) * (b[1] - a[1]);
        if a[1] <= p[1] {
            if b[1] > p[1] && cross > 0.0 {
                wn += 1;
            }
        } else if b[1] <= p[1] && cross < 0.0 {
            wn -= 1;
        }
    }
    wn
}

/// The continuity rule that turns successive centroids p into the smooth feature y.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RoiTracker {
    /// The current feature y in pixels (of the camera frame), if the lumen has been seen.
    pub y: Option<[f64; 2]>,
    /// A pending jump target and how many consecutive frames it has persisted.
    pub pending: Option<([f64; 2], u32)>,
    /// Consecutive frames without a lumen.
    pub lost_frames: u32,
}

/// What the tracker did with one measurement.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TrackEvent {
    /// The measurement was smoothed into y.
    Smoothed,
    /// A jump is held back, waiting for confirmation.
    JumpHeld,
    /// A confirmed jump: y snapped to p.
    JumpAccepted,
    /// First sighting: y = p.
    Acquired,
    /// No lumen this frame: y is kept.
    Lost,
}

impl RoiTracker {
    /// Feeds one centroid (or `None` when no lumen was found) measured in an image of
    /// `width` pixels; returns what happened.
    pub fn update(&mut self, p: Option<[f64; 2]>, width: f64, params: &RoiParams) -> TrackEvent {
        let Some(p) = p else {
            self.lost_frames += 1;
            self.pending = None;
            return TrackEvent::Lost;
        };
        self.lost_frames = 0;
        let Some(y) = self.y else {
            self.y = Some(p);
            return TrackEvent::Acquired;
        };
        let jump = (p[0] - y[0]).hypot(p[1] - y[1]) > params.jump_fraction * width;
        if jump {
            let count = match self.pending {
                Some((q, n))
                    if (q[0] - p[0]).hypot(q[1] - p[1]) <= params.jump_fraction * width =>
                {
                    n + 1
                }
                _ => 1,
            };
            if count >= params.jump_confirm_frames {
                self.y = Some(p);
                self.pending = None;
                TrackEvent::JumpAccepted
            } else {
                self.pending = Some((p, count));
                TrackEvent::JumpHeld
            }
        } else {
            self.pending = None;
            let a = params.smoothing;
            self.y = Some([y[0] + a * (p[0] - y[0]), y[1] + a * (p[1] - y[1])]);
            TrackEvent::Smoothed
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::depth::DepthKind;

    fn map(w: u32, h: u32, f: impl Fn(u32, u32) -> f32) -> DepthMap {
        let mut v = Vec::new();
        for y in 0..h {
            for x in 0..w {
                v.push(f(x, y));
            }
        }
        DepthMap {
            width: w,
            height: h,
            values: v,
            kind: DepthKind::MetricRay,
        }
    }

    #[test]
    fn single_blob_centroid() {
        // A 4x4 deep blob in a 20x20 map: exactly 16 of 400 = 4 % are deep, ceil(5 %) = 20 pixels
        // means the next level (1.0) ties with everything else, so make the background a ramp.
        let m = map(20, 20, |x, y| {
            if (10..14).contains(&x) && (4..8).contains(&y) {
                10.0
            } else {
                (x + y) as f32 * 0.01
            }
        });
        let p = RoiParams {
            deep_fraction: 0.04,
            ..Default::default()
        };
        let r = extract(&m, &p, None).unwrap();
        assert_eq!(r.area, 16);
        assert!((r.centroid[0] - 12.0).abs() < 1e-12 && (r.centroid[1] - 6.0).abs() < 1e-12);
    }

    #[test]
    fn two_blobs_largest_wins() {
        let m = map(30, 30, |x, y| {
            if (2..5).contains(&x) && (2..5).contains(&y) {
                9.0 // 9 pixels, deeper
            } else if (20..25).contains(&x) && (20..24).contains(&y) {
                8.0 // 20 pixels
            } else {
                1.0 + 0.001 * x as f32
            }
        });
        let p = RoiParams {
            deep_fraction: 29.0 / 900.0,
            ..Default::default()
        };
        let r = extract(&m, &p, None).unwrap();
        assert_eq!(r.deep_pixels, 29);
        assert_eq!(r.area, 20);
        assert!((r.centroid[0] - 22.5).abs() < 1e-12 && (r.centroid[1] - 22.0).abs() < 1e-12);
    }

    #[test]
    fn blob_on_border() {
        let m = map(16, 16, |x, y| {
            if x < 3 && y < 3 {
                5.0
            } else {
                1.0 + 0.01 * y as f32
            }
        });
        let p = RoiParams {
            deep_fraction: 9.0 / 256.0,
            ..Default::default()
        };
        let r = extract(&m, &p, None).unwrap();
        assert_eq!(r.area, 9);
        assert_eq!(r.centroid, [1.5, 1.5]);
        assert!(r.contour.len() >= 4);
    }

    #[test]
    fn diagonal_pixels_are_connected() {
        let m = map(
            10,
            10,
            |x, y| if x == y { 3.0 } else { 1.0 + 0.001 * x as f32 },
        );
        let p = RoiParams {
            deep_fraction: 0.1,
            ..Default::default()
        };
        let r = extract(&m, &p, None).unwrap();
        assert_eq!(r.area, 10);
    }

    #[test]
    fn ties_at_threshold_are_included_and_equal_components_broken_deterministically() {
        // Two equal 2x2 blobs of equal depth: the tie goes to the one nearer the previous y.
        let m = map(20, 20, |x, y| {
            if ((2..4).contains(&x) || (15..17).contains(&x)) && (8..10).contains(&y) {
                4.0
            } else {
                1.0 + 0.0001 * (x * y) as f32
            }
        });
        let p = RoiParams {
            deep_fraction: 0.005,
            ..Default::default()
        }; // k = 2 < 8 tied pixels
        let r = extract(&m, &p, Some([16.0, 9.0])).unwrap();
        assert_eq!(r.deep_pixels, 8);
        assert_eq!(r.area, 4);
        assert_eq!(r.centroid, [16.0, 9.0]);
        let r = extract(&m, &p, Some([3.0, 9.0])).unwrap();
        assert_eq!(r.centroid, [3.0, 9.0]);
        let r = extract(&m, &p, None).unwrap();
        assert_eq!(r.centroid, [3.0, 9.0], "first in row-major order");
    }

    #[test]
    fn all_equal_depth_has_no_lumen() {
        assert!(extract(&map(8, 8, |_, _| 2.0), &RoiParams::default(), None).is_none());
        assert!(extract(&map(8, 8, |_, _| f32::NAN), &RoiParams::default(), None).is_none());
    }

    #[test]
    fn ring_region_centroid_moved_inside() {
        // A ring of deep pixels: the centre of mass is in the hole, so p moves onto the ring.
        let m = map(41, 41, |x, y| {
            let r = ((x as f64 - 20.0).powi(2) + (y as f64 - 20.0).powi(2)).sqrt();
            if (8.0..10.0).contains(&r) {
                5.0
            } else {
                1.0 + 0.0001 * x as f32
            }
        });
        let deep = m.values.iter().filter(|&&v| v == 5.0).count();
        let p = RoiParams {
            deep_fraction: deep as f64 / (41.0 * 41.0),
            ..Default::default()
        };
        let r = extract(&m, &p, None).unwrap();
        let (x, y) = (r.centroid[0] as usize, r.centroid[1] as usize);
        assert!(
            r.mask[y * 41 + x],
            "centroid {:?} must lie on the ring",
            r.centroid
        );
    }

    #[test]
    fn c_shaped_region_wrapping_round_the_centre_keeps_p_on_the_region() {
        // A C: three quarters of a ring (the lumen seen wrapping round a fold). Its centre of
        // mass lies in the open hole; p must move onto the C, next to where the mass is.
        let m = map(41, 41, |x, y| {
            let (dx, dy) = (x as f64 - 20.0, y as f64 - 20.0);
            let r = dx.hypot(dy);
            if (8.0..11.0).contains(&r) && !(dx > 0.0 && dy.abs() < 6.0) {
                5.0
            } else {
                1.0 + 0.0001 * y as f32
            }
        });
        let deep = m.values.iter().filter(|&&v| v == 5.0).count();
        let p = RoiParams {
            deep_fraction: deep as f64 / (41.0 * 41.0),
            ..Default::default()
        };
        let r = extract(&m, &p, None).unwrap();
        assert_eq!(r.area, deep, "the C is one 8-connected component");
        let (x, y) = (r.centroid[0] as usize, r.centroid[1] as usize);
        assert!(
            r.mask[y * 41 + x],
            "centroid {:?} must lie on the C",
            r.centroid
        );
        assert!(
            r.centroid[0] < 20.0,
            "the C opens to +x, so its mass (and p) is on the -x side: {:?}",
            r.centroid
        );
    }

    /// A frame as a depth source sees a real scope's image: a lumen (a deep blob) off-centre
    /// inside the round field of view, and black corners outside it that the source rates as
    /// the farthest pixels of all.
    fn masked_frame(w: u32, h: u32, frac: f64, lumen: [f64; 2]) -> DepthMap {
        map(w, h, |x, y| {
            if !in_field_of_view(x as usize, y as usize, w as usize, h as usize, frac) {
                return 50.0;
            }
            let d = (x as f64 + 0.5 - lumen[0]).hypot(y as f64 + 0.5 - lumen[1]);
            (0.02 + 0.2 * (-d * d / 40.0).exp() + 0.0001 * x as f64) as f32
        })
    }

    #[test]
    fn the_roi_never_leaves_a_round_field_of_view() {
        let (w, h) = (64u32, 48u32);
        let frac = 0.95;
        let inside = |r: &Roi| {
            r.mask.iter().enumerate().filter(|(_, &m)| m).all(|(i, _)| {
                in_field_of_view(i % w as usize, i / w as usize, w as usize, h as usize, frac)
            }) && in_field_of_view(
                r.centroid[0] as usize,
                r.centroid[1] as usize,
                w as usize,
                h as usize,
                frac,
            )
        };
        let masked = RoiParams {
            fov_mask_radius_frac: Some(frac),
            ..Default::default()
        };
        // The lumen near each edge of the field of view, and in the middle.
        for lumen in [
            [32.0, 24.0],
            [12.0, 24.0],
            [52.0, 24.0],
            [32.0, 6.0],
            [32.0, 42.0],
        ] {
            let m = masked_frame(w, h, frac, lumen);
            // Without the mask the ROI locks onto a black corner (the failure on real frames).
            let r = extract(&m, &RoiParams::default(), None).unwrap();
            assert!(
                !inside(&r),
                "{lumen:?}: the unmasked ROI should have taken the corners"
            );
            let r = extract(&m, &masked, None).unwrap();
            assert!(
                inside(&r),
                "{lumen:?}: ROI outside the field of view: {:?}",
                r.centroid
            );
            assert!(
                (r.centroid[0] - lumen[0]).hypot(r.centroid[1] - lumen[1]) < 4.0,
                "{lumen:?}: {:?}",
                r.centroid
            );
        }
        // Any map at all: the ROI stays inside the field of view.
        let mut state = 0x2545_f491_4f6c_dd1du64;
        for _ in 0..200 {
            let values = (0..w * h)
                .map(|_| {
                    state ^= state << 13;
                    state ^= state >> 7;
                    state ^= state << 17;
                    (state % 1000) as f32
                })
                .collect();
            let m = DepthMap {
                width: w,
                height: h,
                values,
                kind: DepthKind::MetricRay,
            };
            if let Some(r) = extract(&m, &masked, None) {
                assert!(inside(&r), "{:?}", r.centroid);
            }
        }
        // An all-black view inside the mask (no lumen) has no ROI, whatever the corners hold.
        let m = map(w, h, |x, y| {
            if in_field_of_view(x as usize, y as usize, w as usize, h as usize, frac) {
                0.1
            } else {
                50.0
            }
        });
        assert!(extract(&m, &masked, None).is_none());
        assert!(RoiParams {
            fov_mask_radius_frac: Some(0.0),
            ..Default::default()
        }
        .validate()
        .unwrap_err()
        .contains("fov_mask_radius_frac"));
    }

    #[test]
    fn tracker_follows_a_jump_that_persists_even_while_it_drifts() {
        let p = RoiParams::default();
        let mut t = RoiTracker::default();
        t.update(Some([20.0, 50.0]), 100.0, &p);
        // A real jump to the far side that keeps moving a little each frame.
        assert_eq!(
            t.update(Some([80.0, 50.0]), 100.0, &p),
            TrackEvent::JumpHeld
        );
        assert_eq!(
            t.update(Some([82.0, 51.0]), 100.0, &p),
            TrackEvent::JumpHeld
        );
        assert_eq!(
            t.update(Some([84.0, 52.0]), 100.0, &p),
            TrackEvent::JumpAccepted
        );
        assert_eq!(t.y.unwrap(), [84.0, 52.0]);
        // Two alternating spurious jumps never confirm each other.
        let mut t = RoiTracker::default();
        t.update(Some([50.0, 50.0]), 100.0, &p);
        for k in 0..6 {
            let q = if k % 2 == 0 {
                [5.0, 50.0]
            } else {
                [95.0, 50.0]
            };
            assert_eq!(t.update(Some(q), 100.0, &p), TrackEvent::JumpHeld);
        }
        assert_eq!(t.y.unwrap(), [50.0, 50.0]);
        // Losing the lumen drops a pending jump; y is kept.
        t.update(Some([95.0, 50.0]), 100.0, &p);
        assert_eq!(t.update(None, 100.0, &p), TrackEvent::Lost);
        assert!(t.pending.is_none());
        assert_eq!(t.y.unwrap(), [50.0, 50.0]);
    }

    #[test]
    fn tracker_holds_single_frame_jumps() {
        let p = RoiParams::default();
        let mut t = RoiTracker::default();
        assert_eq!(
            t.update(Some([50.0, 50.0]), 100.0, &p),
            TrackEvent::Acquired
        );
        assert_eq!(
            t.update(Some([52.0, 50.0]), 100.0, &p),
            TrackEvent::Smoothed
        );
        let y = t.y.unwrap();
        assert!((y[0] - 51.4).abs() < 1e-12);
        assert_eq!(
            t.update(Some([95.0, 50.0]), 100.0, &p),
            TrackEvent::JumpHeld
        );
        assert_eq!(t.y.unwrap(), y);
        assert_eq!(
            t.update(Some([52.0, 50.0]), 100.0, &p),
            TrackEvent::Smoothed
        );
        for _ in 0..2 {
            assert_eq!(
                t.update(Some([95.0, 50.0]), 100.0, &p),
                TrackEvent::JumpHeld
            );
        }
        assert_eq!(
            t.update(Some([95.0, 50.0]), 100.0, &p),
            TrackEvent::JumpAccepted
        );
        assert_eq!(t.y.unwrap(), [95.0, 50.0]);
        assert_eq!(t.update(None, 100.0, &p), TrackEvent::Lost);
        assert_eq!(t.lost_frames, 1);
    }
}

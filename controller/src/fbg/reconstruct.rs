//! From curvature and torsion along the arc length to the 3-D shape: interpolation and the
//! integration of the material frames from the known base frame.

use nalgebra::{Matrix3, Vector3};

/// Linear interpolation of samples `ys` given at increasing `xs`, at `x`; constant beyond
/// the ends. `xs` must be non-empty and as long as `ys`.
pub fn interp<T: Copy + Lerp>(xs: &[f64], ys: &[T], x: f64) -> T {
    let n = xs.len().min(ys.len());
    if n == 1 || x <= xs[0] {
        return ys[0];
    }
    if x >= xs[n - 1] {
        return ys[n - 1];
    }
    // Binary search for the interval.
    let i =
        match xs[..n].binary_search_by(|v| v.partial_cmp(&x).unwrap_or(std::cmp::Ordering::Less)) {
            Ok(i) => return ys[i],
            Err(i) => i, // xs[i-1] < x < xs[i]
        };
    let t = (x - xs[i - 1]) / (xs[i] - xs[i - 1]);
    ys[i - 1].lerp(ys[i], t)
}

/// Values that can be linearly interpolated.
pub trait Lerp {
    /// `self + t (other - self)`.
    fn lerp(self, other: Self, t: f64) -> Self;
}

impl Lerp for f64 {
    fn lerp(self, other: Self, t: f64) -> Self {
        self + t * (other - self)
    }
}

impl<const N: usize> Lerp for [f64; N] {
    fn lerp(self, other: Self, t: f64) -> Self {
        let mut o = self;
        for k in 0..N {
            o[k] = self[k] + t * (other[k] - self[k]);
        }
        o
    }
}

fn hat(w: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -w.z, w.y, w.z, 0.0, -w.x, -w.y, w.x, 0.0)
}

/// The exact motion of a frame over arc length `h` under a constant body rotation rate `u`
/// (1/m) and unit tangent speed along body z: returns `(dR, dp)` with
/// `R+ = R dR`, `p+ = p + R dp` (the SE(3) exponential of the twist `(e3, u) h`).
pub fn frame_step(u: &Vector3<f64>, h: f64) -> (Matrix3<f64>, Vector3<f64>) {
    let phi = u * h;
    let th2 = phi.norm_squared();
    let th = th2.sqrt();
    let k = hat(&phi);
    let k2 = k * k;
    // Coefficients of Rodrigues' formula and of the SE(3) left Jacobian, with series near 0.
    let (a, b, c) = if th < 1e-4 {
        (1.0 - th2 / 6.0, 0.5 - th2 / 24.0, 1.0 / 6.0 - th2 / 120.0)
    } else {
        let (s, co) = th.sin_cos();
        (s / th, (1.0 - co) / th2, (th - s) / (th2 * th))
    };
    let dr = Matrix3::identity() + k * a + k2 * b;
    let v = Matrix3::identity() + k * b + k2 * c;
    let dp = v * Vector3::new(0.0, 0.0, h);
    (dr, dp)
}

/// Integrates the material frames of a rod from the base frame (identity: d1 = x, d2 = y,
/// tangent d3 = +z, at the origin) along the arc length, with `dR/ds = R [u]x`,
/// `dp/ds = R e3`, `u = (kappa1, kappa2, tau)`.
///
/// `kappa` (1/m) and `tau` (rad/m) are given at increasing nodes `s` (m) and vary linearly in
/// between; each interval is cut into `substeps` pieces, each moved exactly under the rate at
/// its midpoint (exact for piecewise constant fields, second order otherwise). Returns the
/// position (m, base frame) and rotation (base from material) at every node. The first node
/// sits at the base whatever its `s`.
pub fn integrate_frames(
    s: &[f64],
    kappa: &[[f64; 2]],
    tau: &[f64],
    substeps: usize,
) -> (Vec<[f64; 3]>, Vec<Matrix3<f64>>) {
    let n = s.len().min(kappa.len()).min(tau.len());
    let mut pts = Vec::with_capacity(n);
    let mut rots = Vec::with_capacity(n);
    if n == 0 {
        return (pts, rots);
    }
    let m = substeps.max(1);
    let mut r = Matrix3::identity();
    let mut p = Vector3::zeros();
    pts.push([0.0; 3]);
    rots.push(r);
    for i in 1..n {
        let h = (s[i] - s[i - 1]) / m as f64;
        if h.is_finite() && h > 0.0 {
            for k in 0..m {
                let t = (k as f64 + 0.5) / m as f64;
                let u = Vector3::new(
                    kappa[i - 1][0] + t * (kappa[i][0] - kappa[i - 1][0]),
                    kappa[i - 1][1] + t * (kappa[i][1] - kappa[i - 1][1]),
                    tau[i - 1] + t * (tau[i] - tau[i - 1]),
                );
                let (dr, dp) = frame_step(&u, h);
                p += r * dp;
                r *= dr;
            }
        }
        pts.push([p.x, p.y, p.z]);
        rots.push(r);
    }
    (pts, rots)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interp_linear_and_clamped() {
        let xs = [0.0, 1.0, 3.0];
        let ys = [0.0, 2.0, 6.0];
        assert_eq!(interp(&xs, &ys, -1.0), 0.0);
        assert_eq!(interp(&xs, &ys, 2.0), 4.0);
        assert_eq!(interp(&xs, &ys, 1.0), 2.0);
        assert_eq!(interp(&xs, &ys, 9.0), 6.0);
    }

    #[test]
    fn arc_about_d1_bends_towards_minus_y() {
        // Constant kappa1 = k: a circle of radius 1/k in the y-z plane, centre at (0, -1/k, 0).
        let k = 5.0;
        let s: Vec<f64> = (0..=20).map(|i| i as f64 * 0.02).collect();
        let (p, r) = integrate_frames(&s, &vec![[k, 0.0]; 21], &[0.0; 21], 1);
        let l = 0.4;
        let want = [0.0, -(1.0 - (k * l).cos()) / k, (k * l).sin() / k];
        for d in 0..3 {
            assert!(
                (p[20][d] - want[d]).abs() < 1e-12,
                "{:?} vs {:?}",
                p[20],
                want
            );
        }
        // Tangent at the end.
        let t = r[20].column(2);
        assert!((t.y + (k * l).sin()).abs() < 1e-12 && (t.z - (k * l).cos()).abs() < 1e-12);
    }

    #[test]
    fn helix_matches_closed_form() {
        // Constant curvature k about d2 and torsion tau: a circular helix with curvature
        // k and geometric torsion tau, axis along (0, k, tau)/w in the base frame.
        let (k, tau) = (8.0f64, 3.0f64);
        let w = (k * k + tau * tau).sqrt();
        let n = 101;
        let s: Vec<f64> = (0..n).map(|i| i as f64 * 0.01).collect();
        let (p, _) = integrate_frames(&s, &vec![[0.0, k]; n], &vec![tau; n], 1);
        let l = 1.0;
        // Pitch along the axis: tau/w per unit length.
        let axis = Vector3::new(0.0, k, tau) / w;
        let tip = Vector3::from(p[n - 1]);
        assert!((tip.dot(&axis) - tau / w * l).abs() < 1e-10);
        let radius = k / (w * w);
        // Chord-length check of a helix: |p(l) - p(0)|^2 = (2 r sin(w l / 2))^2 + (tau l / w)^2.
        let chord2 = (2.0 * radius * (w * l / 2.0).sin()).powi(2) + (tau * l / w).powi(2);
        assert!(
            (tip.norm_squared() - chord2).abs() < 1e-10,
            "{} {}",
            tip.norm_squared(),
            chord2
        );
    }
}

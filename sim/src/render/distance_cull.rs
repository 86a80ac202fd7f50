//! Distance culling (see "Distance culling" in the [`super`] module doc): the far limit of the
//! visibility buffer, the margins that decide whether a frame drawn within a distance is exact,
//! and the deepest pixel of a frame they are applied to.

/// Far limit of the renderer's visibility buffer, in metres (beyond it nothing is drawn).
pub const FAR_M: f64 = 20.0;

/// Distance culling: a frame drawn within `F` is kept if `margin x deepest + slack <= F`.
const DISTANCE_CULL_MARGIN: f64 = 1.2;
/// Distance culling slack, m (covers the interpolated z-buffer value's excess over the exact
/// ray depth: at most a triangle's size).
const DISTANCE_CULL_SLACK_M: f64 = 0.03;
/// The next frame is culled at `growth x deepest + slack`.
const DISTANCE_CULL_GROWTH: f64 = 1.5;
/// The distance culling never goes below this, m.
const DISTANCE_CULL_MIN_M: f64 = 0.1;

/// The deepest pixel of a ray-depth image, m; infinite if any pixel has no surface.
pub(super) fn deepest_m(depth_m: &[f32]) -> f64 {
    depth_m.iter().fold(
        0.0f32,
        |a, &d| if d.is_nan() { f32::INFINITY } else { a.max(d) },
    ) as f64
}

/// Whether a frame drawn within `far_m` of the lens, whose deepest pixel is `deepest_m`, must be
/// drawn again whole: its surfaces are not all well inside the distance.
pub(super) fn must_redraw(far_m: f64, deepest_m: f64) -> bool {
    let needed_m = deepest_m * DISTANCE_CULL_MARGIN + DISTANCE_CULL_SLACK_M;
    far_m < FAR_M && (needed_m.is_nan() || needed_m > far_m)
}

/// The next frame's distance after a frame whose deepest pixel is `deepest_m`: room for the
/// view to open up by half.
pub(super) fn next_far_m(deepest_m: f64) -> f64 {
    if deepest_m.is_finite() {
        (DISTANCE_CULL_GROWTH * deepest_m + DISTANCE_CULL_SLACK_M).clamp(DISTANCE_CULL_MIN_M, FAR_M)
    } else {
        FAR_M
    }
}

//! Loops of the shaft, measured on a shape polyline (pure math: the twin applies it to the true
//! shape and to the FBG-reconstructed one, the robot to its FBG shape alone).
//!
//! * [`turning_angle_rad`]: total (unsigned) turning of the tangent along a polyline.
//! * [`writhe`]: the Gauss writhe of an open polyline (midpoint rule), which separates a
//!   non-planar loop (alpha loop: |Wr| near 1) from a planar S or N shape (Wr near 0).
//! * [`find_loops`]: stretches of the shaft whose tangent turns back on itself (at least
//!   [`LoopParams::min_turn_rad`], default a U-turn and a quarter, within
//!   [`LoopParams::window_m`] of arc length): the N and alpha loops a straight shaft forms when
//!   it is pushed into a mobile sigmoid (loops in about 91 % of colonoscopies, an N-sigmoid loop
//!   in 79 %; Shah et al., Gastrointest. Endosc. 52:1, 2000). A lumen that itself turns back
//!   (a tight sigmoid) also counts: the detector measures the shaft, not the anatomy; pair it
//!   with [`InsertionEfficiency`], which tells a stalled tip from a followed lumen.
//! * [`InsertionEfficiency`]: tip advance along the lumen per unit of shaft insertion over a
//!   sliding window of insertion (default 50 mm).
//! * [`FollowTheLeader`]: what the robot can measure instead (it does not know the lumen): how
//!   far the inserted shaft has left the path it lay on a window of insertion ago. A shaft that
//!   follows its tip (the follow-the-leader motion the paper's fbgCons2 assumes for the
//!   passive part) lies where it lay, one window further in; a shaft whose tip stalls puts the
//!   inserted length into a bow or a loop, and its points move off the old path by about that
//!   length. Computed from the FBG shape and the insertion axis alone.

use std::collections::VecDeque;

use serde::{Deserialize, Serialize};

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
fn norm(a: [f64; 3]) -> f64 {
    dot(a, a).sqrt()
}

/// Angle between consecutive segments at each interior vertex (rad; 0 for degenerate
/// segments), length `points.len() - 2` (empty for fewer than 3 points).
pub fn vertex_turns_rad(points: &[[f64; 3]]) -> Vec<f64> {
    if points.len() < 3 {
        return Vec::new();
    }
    points
        .windows(3)
        .map(|w| {
            let a = sub(w[1], w[0]);
            let b = sub(w[2], w[1]);
            let (na, nb) = (norm(a), norm(b));
            if na > 1e-12 && nb > 1e-12 {
                (dot(a, b) / (na * nb)).clamp(-1.0, 1.0).acos()
            } else {
                0.0
            }
        })
        .collect()
}

/// Total unsigned turning angle of the tangent along the polyline, rad (2 pi for one full loop).
pub fn turning_angle_rad(points: &[[f64; 3]]) -> f64 {
    vertex_turns_rad(points).iter().sum()
}

/// Gauss writhe of an open polyline (midpoint rule over segment pairs):
/// Wr = 1 / (4 pi) sum_{i != j} ((t_i x t_j) . (r_i - r_j)) / |r_i - r_j|^3 l_i l_j.
/// O(n^2); the FBG shape has tens of nodes.
pub fn writhe(points: &[[f64; 3]]) -> f64 {
    let n = points.len();
    if n < 3 {
        return 0.0;
    }
    let segs: Vec<([f64; 3], [f64; 3])> = points
        .windows(2)
        .map(|w| {
            let d = sub(w[1], w[0]);
            (
                [
                    0.5 * (w[0][0] + w[1][0]),
                    0.5 * (w[0][1] + w[1][1]),
                    0.5 * (w[0][2] + w[1][2]),
                ],
                d,
            )
        })
        .collect();
    let mut wr = 0.0;
    for i in 0..segs.len() {
        for j in (i + 2)..segs.len() {
            let r = sub(segs[i].0, segs[j].0);
            let d = norm(r);
            if d > 1e-9 {
                wr += dot(cross(segs[i].1, segs[j].1), r) / (d * d * d);
            }
        }
    }
    // Each unordered pair counted once; the sum over i != j is twice that.
    2.0 * wr / (4.0 * std::f64::consts::PI)
}

/// Parameters of [`find_loops`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopParams {
    /// Arc length over which the tangent's turning is summed, m (default 0.3 m: the size of
    /// a sigmoid loop; a longer window adds up the colon's own flexures).
    pub window_m: f64,
    /// Turning within the window that makes a loop, rad (default 1.25 pi = 225 degrees: more
    /// than a U-turn, so one lumen bend followed by the shaft does not count).
    pub min_turn_rad: f64,
}

impl Default for LoopParams {
    fn default() -> Self {
        Self {
            window_m: 0.3,
            min_turn_rad: 1.25 * std::f64::consts::PI,
        }
    }
}

/// One loop of the shaft.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ShaftLoop {
    /// Arc length of the loop's start and end along the polyline, m (from its first point).
    pub s_start_m: f64,
    /// End of the loop, m.
    pub s_end_m: f64,
    /// Turning of the tangent over the loop, rad.
    pub turn_rad: f64,
    /// Size: the largest distance between two points of the loop, m.
    pub size_m: f64,
}

/// Loops along the polyline (proximal first): maximal runs of vertices whose centred window
/// of `window_m` turns by at least `min_turn_rad`; overlapping windows merge into one loop.
pub fn find_loops(points: &[[f64; 3]], params: &LoopParams) -> Vec<ShaftLoop> {
    let n = points.len();
    if n < 3 || params.window_m.is_nan() || params.window_m <= 0.0 {
        return Vec::new();
    }
    let mut s = vec![0.0; n];
    for i in 1..n {
        s[i] = s[i - 1] + norm(sub(points[i], points[i - 1]));
    }
    let turns = vertex_turns_rad(points); // turns[k] at vertex k + 1
                                          // Prefix sums of the turning for window sums.
    let mut cum = vec![0.0; n];
    for k in 0..turns.len() {
        cum[k + 2] = cum[k + 1] + turns[k];
    }
    let turn_between = |a: usize, b: usize| if b > a { cum[b] - cum[a] } else { 0.0 };
    // For each start vertex a, the furthest b with s[b] - s[a] <= window: windows that turn
    // enough mark [a, b] as looped.
    let mut looped = vec![false; n];
    let mut b = 0;
    for a in 0..n {
        if b < a {
            b = a;
        }
        while b + 1 < n && s[b + 1] - s[a] <= params.window_m {
            b += 1;
        }
        // Turning at vertices strictly inside [a, b].
        let t = turn_between(a + 1, b);
        if t >= params.min_turn_rad {
            for v in looped.iter_mut().take(b + 1).skip(a) {
                *v = true;
            }
        }
    }
    let mut out = Vec::new();
    let mut i = 0;
    while i < n {
        if !looped[i] {
            i += 1;
            continue;
        }
        let start = i;
        while i + 1 < n && looped[i + 1] {
            i += 1;
        }
        let end = i;
        let mut size: f64 = 0.0;
        for p in start..=end {
            for q in (p + 1)..=end {
                size = size.max(norm(sub(points[p], points[q])));
            }
        }
        out.push(ShaftLoop {
            s_start_m: s[start],
            s_end_m: s[end],
            turn_rad: turn_between(start + 1, end),
            size_m: size,
        });
        i += 1;
    }
    out
}

/// Insertion efficiency: tip advance along the lumen per unit of shaft insertion over a sliding
/// window of insertion.
///
/// Push a sample per control step; the efficiency is (progress now - progress when the shaft
/// was `window_m` less inserted) / (insertion now - insertion then). While the shaft has not yet
/// advanced a whole window there is no value; retraction shortens the history.
#[derive(Debug, Clone, PartialEq)]
pub struct InsertionEfficiency {
    window_m: f64,
    /// (insertion, progress) samples with strictly increasing insertion.
    hist: VecDeque<(f64, f64)>,
}

impl InsertionEfficiency {
    /// A tracker with a window of `window_m` of insertion (the 50 mm: 0.05).
    pub fn new(window_m: f64) -> Self {
        Self {
            window_m: window_m.max(1e-6),
            hist: VecDeque::new(),
        }
    }

    /// Adds a sample: shaft insertion and tip progress along the lumen, both in metres. Returns
    /// the efficiency over the last window, when a whole window has been inserted.
    pub fn push(&mut self, insertion_m: f64, progress_m: f64) -> Option<f64> {
        if !(insertion_m.is_finite() && progress_m.is_finite()) {
            return self.value();
        }
        // Pulling back: forget the samples beyond the current insertion (the window restarts
        // from where the shaft is now).
        while self.hist.back().is_some_and(|&(q, _)| q >= insertion_m) {
            self.hist.pop_back();
        }
        self.hist.push_back((insertion_m, progress_m));
        // Keep one sample at or beyond the window's start.
        while self.hist.len() > 2
            && self
                .hist
                .get(1)
                .is_some_and(|&(q, _)| insertion_m - q >= self.window_m)
        {
            self.hist.pop_front();
        }
        self.value()
    }

    /// The efficiency over the last window, if a whole window of insertion has been seen.
    pub fn value(&self) -> Option<f64> {
        let (&(q0, p0), &(q1, p1)) = (self.hist.front()?, self.hist.back()?);
        let dq = q1 - q0;
        if dq + 1e-12 < self.window_m || dq <= 0.0 {
            return None;
        }
        Some((p1 - p0) / dq)
    }
}

/// Points of a polyline at arc lengths `s_m` (increasing), resampled from the entry (arc length
/// `s_entry_m`) to its end every `step_m`, relative to the point at the entry.
fn inserted_part(points: &[[f64; 3]], s_m: &[f64], s_entry_m: f64, step_m: f64) -> Vec<[f64; 3]> {
    let n = points.len().min(s_m.len());
    if n < 2 || step_m.is_nan() || step_m <= 0.0 || !s_entry_m.is_finite() {
        return Vec::new();
    }
    let at = |s: f64| -> [f64; 3] {
        let i = s_m[..n].partition_point(|&v| v <= s).clamp(1, n - 1);
        let (s0, s1) = (s_m[i - 1], s_m[i]);
        let t = if s1 > s0 {
            ((s - s0) / (s1 - s0)).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let (a, b) = (points[i - 1], points[i]);
        [
            a[0] + t * (b[0] - a[0]),
            a[1] + t * (b[1] - a[1]),
            a[2] + t * (b[2] - a[2]),
        ]
    };
    let s_end = s_m[n - 1];
    let s0 = s_entry_m.clamp(s_m[0], s_end);
    let origin = at(s0);
    let mut out = Vec::new();
    let mut s = s0;
    while s <= s_end + 1e-12 {
        out.push(sub(at(s), origin));
        s += step_m;
    }
    out
}

/// The follow-the-leader residual of the inserted shaft (see the module docs): push the shaft's
/// shape each control step; the residual is the largest distance between the inserted shaft now
/// and the inserted shaft of one window of insertion ago, point by point at equal arc length
/// from the entry, over the part that was inserted then less its distal `exclude_tip_m` (the
/// steerable section, which the controller moves on purpose; the paper's fbgCons2 likewise
/// applies follow-the-leader to the passive part only).
///
/// The shapes must be given in a frame that does not turn with the insertion: the FBG
/// reconstruction's base frame does not, as long as the shaft outside the body is held straight
/// on the insertion axis (the wheels and the guide) and does not roll.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FollowTheLeader {
    window_m: f64,
    step_m: f64,
    exclude_tip_m: f64,
    /// (insertion, inserted shape resampled from the entry) with strictly increasing insertion.
    hist: VecDeque<(f64, Vec<[f64; 3]>)>,
}

impl FollowTheLeader {
    /// A tracker over `window_m` of insertion (50 mm: the efficiency's window), comparing shapes
    /// every `step_m` of arc length, leaving out the distal `exclude_tip_m` (the active section).
    pub fn new(window_m: f64, step_m: f64, exclude_tip_m: f64) -> Self {
        Self {
            window_m: window_m.max(1e-6),
            step_m: step_m.max(1e-4),
            exclude_tip_m: if exclude_tip_m.is_finite() {
                exclude_tip_m.max(0.0)
            } else {
                0.0
            },
            hist: VecDeque::new(),
        }
    }

    /// Adds a shape: node positions and their arc lengths from the proximal end (increasing,
    /// the tip last), and the inserted length past the entry, all in metres. Returns the
    /// residual over the last window, in metres, once a whole window has been inserted.
    pub fn push(&mut self, points: &[[f64; 3]], s_m: &[f64], insertion_m: f64) -> Option<f64> {
        let Some(&s_tip) = s_m.last() else {
            return self.residual();
        };
        if !insertion_m.is_finite() || points.iter().flatten().any(|v| !v.is_finite()) {
            return self.residual();
        }
        let shape = inserted_part(points, s_m, s_tip - insertion_m, self.step_m);
        if shape.is_empty() {
            return self.residual();
        }
        while self.hist.back().is_some_and(|&(q, _)| q >= insertion_m) {
            self.hist.pop_back();
        }
        self.hist.push_back((insertion_m, shape));
        while self.hist.len() > 2
            && self
                .hist
                .get(1)
                .is_some_and(|(q, _)| insertion_m - q >= self.window_m)
        {
            self.hist.pop_front();
        }
        self.residual()
    }

    /// The residual over the last window, m, if a whole window of insertion has been seen.
    pub fn residual(&self) -> Option<f64> {
        let ((q0, old), (q1, now)) = (self.hist.front()?, self.hist.back()?);
        if q1 - q0 + 1e-12 < self.window_m {
            return None;
        }
        let skip = (self.exclude_tip_m / self.step_m).ceil() as usize;
        let n = old.len().saturating_sub(skip).max(1);
        Some(
            old.iter()
                .zip(now.iter())
                .take(n)
                .map(|(a, b)| norm(sub(*a, *b)))
                .fold(0.0, f64::max),
        )
    }

    /// Forgets every shape seen (the next value comes after a whole new window of insertion).
    pub fn clear(&mut self) {
        self.hist.clear();
    }

    /// The efficiency the residual implies: 1 - residual / insertion over the window, clamped to
    /// [0, 1] (1: the shaft slid along its own path; 0: all the inserted length went sideways).
    pub fn efficiency(&self) -> Option<f64> {
        let r = self.residual()?;
        let dq = self.hist.back()?.0 - self.hist.front()?.0;
        Some((1.0 - r / dq).clamp(0.0, 1.0))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn circle(r: f64, turns: f64, n: usize, pitch: f64) -> Vec<[f64; 3]> {
        (0..=n)
            .map(|k| {
                let a = std::f64::consts::TAU * turns * k as f64 / n as f64;
                [r * a.cos(), r * a.sin(), pitch * a / std::f64::consts::TAU]
            })
            .collect()
    }

    #[test]
    fn straight_line_has_no_turn_no_writhe_no_loop() {
        let p: Vec<[f64; 3]> = (0..40).map(|k| [0.0, 0.0, 0.04 * k as f64]).collect();
        assert!(turning_angle_rad(&p).abs() < 1e-12);
        assert!(writhe(&p).abs() < 1e-12);
        assert!(find_loops(&p, &LoopParams::default()).is_empty());
    }

    #[test]
    fn a_full_circle_turns_two_pi_and_is_one_loop_of_its_diameter() {
        let p = circle(0.04, 1.0, 64, 0.0);
        let t = turning_angle_rad(&p);
        assert!((t - std::f64::consts::TAU).abs() < 0.1, "{t}");
        let loops = find_loops(&p, &LoopParams::default());
        assert_eq!(loops.len(), 1, "{loops:?}");
        assert!((loops[0].size_m - 0.08).abs() < 0.002, "{loops:?}");
        // Planar: no writhe.
        assert!(writhe(&p).abs() < 1e-9);
    }

    #[test]
    fn a_gentle_bend_is_not_a_loop() {
        // A 90-degree bend of 25 mm radius (a tight flexure the shaft follows).
        let mut p: Vec<[f64; 3]> = (0..10).map(|k| [0.0, 0.0, 0.02 * k as f64]).collect();
        let c = circle(0.025, 0.25, 16, 0.0);
        let base = *p.last().unwrap();
        for q in c.iter().skip(1) {
            p.push([base[0] + 0.025 - q[0], 0.0, base[2] + q[1]]);
        }
        assert!(find_loops(&p, &LoopParams::default()).is_empty());
    }

    #[test]
    fn writhe_is_chiral() {
        // A helical turn and its mirror image writhe with opposite signs.
        let p = circle(0.05, 1.5, 300, 0.03);
        let m: Vec<[f64; 3]> = p.iter().map(|q| [q[0], q[1], -q[2]]).collect();
        let (w, wm) = (writhe(&p), writhe(&m));
        assert!(w.abs() > 0.05, "{w}");
        assert!((w + wm).abs() < 1e-9, "{w} {wm}");
    }

    #[test]
    fn efficiency_follows_the_window() {
        let mut e = InsertionEfficiency::new(0.05);
        assert_eq!(e.push(0.0, 0.0), None);
        // The tip follows 1:1 for 60 mm, then stalls.
        let mut last = None;
        for k in 1..=60 {
            last = e.push(0.001 * k as f64, 0.001 * k as f64);
        }
        assert!((last.unwrap() - 1.0).abs() < 1e-9);
        for k in 61..=200 {
            last = e.push(0.001 * k as f64, 0.06);
        }
        assert!(last.unwrap().abs() < 1e-9);
        // Pulling back restarts the window.
        assert_eq!(e.push(0.10, 0.05), None);
    }

    /// A shaft that slides along a fixed bent path (follow the leader) keeps a zero residual;
    /// one whose tip is held while the shaft is pushed bows out and the residual grows with
    /// the pushed length.
    #[test]
    fn follow_the_leader_residual_tells_sliding_from_bowing() {
        // The fibre of the reduction's tests: 1.5 m, proximal end outside on the insertion axis;
        // its inserted part spans a bent path (0.3 m straight, a quarter circle of 0.1 m,
        // straight) up to `tip_s` plus a sideways bow, zero at the entry and the tip.
        let fibre = |inserted: f64, tip_s: f64, bow: f64| -> (Vec<[f64; 3]>, Vec<f64>) {
            let e = crate::reduction::test_shapes::shape(inserted, tip_s, bow);
            (e.points_m, e.s_m)
        };
        let mut ftl = FollowTheLeader::new(0.05, 0.01, 0.0);
        let mut last = None;
        for k in 0..=100 {
            let ins = 0.2 + 0.002 * k as f64;
            let (p, s) = fibre(ins, ins, 0.0);
            last = ftl.push(&p, &s, ins);
        }
        let r = last.expect("a window was inserted");
        assert!(r < 1e-3, "sliding along the path: residual {r}");
        assert!(ftl.efficiency().unwrap() > 0.98);
        // The tip stalls at 0.4 m along the path while 60 mm more shaft is pushed in: the
        // shaft bows out.
        let mut ftl = FollowTheLeader::new(0.05, 0.01, 0.0);
        for k in 0..=30 {
            let ins = 0.4 + 0.002 * k as f64;
            let (p, s) = fibre(ins, 0.4, 0.5 * (ins - 0.4));
            last = ftl.push(&p, &s, ins);
        }
        let r = last.expect("a window was inserted");
        assert!(r > 0.02, "bowing: residual {r}");
        assert!(ftl.efficiency().unwrap() < 0.6, "{:?}", ftl.efficiency());
    }
}

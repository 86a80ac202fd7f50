//! Randomised colon anatomies for the navigation benchmark.
//!
//! [`Anatomy::generate`] draws one colon from the anatomical variability reported for adults
//! (CT colonography where it was measured, anatomy texts otherwise) and lays it out as a
//! [`GeneratorConfig`] centreline with a radius profile and haustral folds, plus the segment
//! labels by arc length (anal canal .. caecum) and each segment's mesentery mobility for the
//! compliant colon.
//!
//! Frame (as the built-in phantoms): the anal verge at the origin, the anal canal along +z
//! (the guide's axis; the body's cranial direction), gravity along -y (the patient supine, +y
//! anterior), the patient's left at -x (descending colon) and right at +x (ascending colon).
//!
//! **The way in.** The scope starts at the anus: the straight anal canal on the entry axis,
//! the anorectal junction turning the rectum posteriorly by 180 degrees less the drawn
//! anorectal angle, a sacral curve turning it back to run cranially, then the rectosigmoid
//! ([`Anatomy::initial_insertion_m`] keeps the scope's start in the straight canal).
//!
//! Every range below names its source. Where the literature gives a mean +- SD, the range is
//! the mean +- 2 SD or the reported range; ranges marked "uncertain" are the author's reading of
//! anatomy texts, not a measured distribution, and should be replaced when a CTC morphometry
//! table is at hand.
//!
//! **Layout.** The centreline is a polyline of waypoints (rectum, a sigmoid loop, the
//! descending colon, the two flexures, a sagging transverse colon, the ascending colon and
//! caecum) whose corners are rounded by circular fillets of drawn radii, sampled every 5 mm;
//! the sigmoid loop's height and the transverse sag are solved for the drawn segment lengths.
//! An earlier layout passed a Catmull-Rom spline *through* the flexure corners: the spline
//! then turned on a 4..25 mm radius in a 15..30 mm lumen whatever the legs were sized for, and
//! every draw was rejected. With fillets the bend radius is the drawn one, unless a corner's
//! legs do not fit its segments (the fillet is then shrunk, and the check below sees it).
//!
//! **Validity.** The phantom is a rigid swept-ring mesh (`phantom.rs`): at a bend of centreline
//! radius R the inner wall lies at R - r, so the rings cross when R <= r and the mesh turns
//! inside out. Draws with a bend under [`MIN_BEND_OVER_RADIUS`] lumen radii or two parts of the
//! tube closer than their radii plus 10 mm are rejected and redrawn from the same stream; this
//! biases the sample away from the most contorted colons (the draws used are reported in
//! [`Anatomy::attempts`]). Real acute flexures are tighter than this mesh can be: a 12..15 mm
//! centreline radius in a 25 mm lumen (R/r about 0.5, the inner wall folded) is anatomy that the
//! rigid mesh cannot represent, so the flexure radii here start at 1.25 r (see
//! [`FLEXURE_BEND_OVER_RADIUS`]).

use serde::{Deserialize, Serialize};

use crate::config::{
    FoldConfig, GeneratorConfig, TissueSegment, MESENTERIC_TETHER_N_PER_M2,
    RETROPERITONEAL_TETHER_N_PER_M2,
};
use crate::rng::SimRng;

/// A closed interval `[lo, hi]` with its source.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Range {
    /// Lower bound.
    pub lo: f64,
    /// Upper bound.
    pub hi: f64,
    /// Where the range comes from.
    pub source: &'static str,
}

impl Range {
    const fn new(lo: f64, hi: f64, source: &'static str) -> Range {
        Range { lo, hi, source }
    }

    /// Whether `v` lies in the range (with a 1e-9 tolerance).
    pub fn contains(&self, v: f64) -> bool {
        v >= self.lo - 1e-9 && v <= self.hi + 1e-9
    }

    fn draw(&self, rng: &mut SimRng) -> f64 {
        rng.range(self.lo, self.hi)
    }
}

/// Utano K et al., "Bowel habits and gender correlate with colon length measured by CT
/// colonography", Jpn J Radiol 40:298-307 (2022): 295 adults, 150.3 +- 18.5 cm, range
/// 109.7..195.9 cm (centreline, anal verge to caecum). Khashab MA et al., Endoscopy
/// 41:674-678 (2009) report 189.5 +- 26.3 cm in 505 adults at CTC; the range covers both
/// means.
pub const TOTAL_LENGTH_M: Range = Range::new(
    1.10,
    1.96,
    "Utano 2022 (CTC, range 109.7-195.9 cm); Khashab 2009 mean 189.5 cm",
);
/// Anal canal 2.5..5 cm, from the anal verge to the anorectal ring at the levator ani (Barleben
/// A, Mills S, "Anorectal anatomy and physiology", Surg Clin North Am 90:1-15 (2010)).
pub const ANAL_CANAL_LENGTH_M: Range = Range::new(0.025, 0.05, "Barleben & Mills 2010 (2.5-5 cm)");
/// Anorectal angle at rest (interior, between the anal canal's axis and the rectum's):
/// 104.5 +- 10.3 degrees in 69 continent adults at defecography (Int J Colorectal Dis 14:131-135
/// (1999), doi 10.1007/s003840050198); mean +- 2 SD. (82..149 degrees in 29 young volunteers,
/// J Korean Radiol Soc 31:719 (1994).)
pub const ANORECTAL_ANGLE_DEG: Range = Range::new(
    84.0,
    125.0,
    "defecography, 104.5 +- 10.3 deg at rest (doi 10.1007/s003840050198), mean +- 2 SD",
);
/// Lumen diameter of the anal canal with the scope in it, 20..25 mm (uncertain: the canal is
/// closed at rest and opens around the instrument; a 13 mm colonoscope in a guide of 17 mm
/// needs at least that).
pub const ANAL_CANAL_DIAMETER_M: Range = Range::new(
    0.020,
    0.025,
    "uncertain (closed at rest; distended around the scope)",
);
/// Straight anal canal kept before the anorectal fillet starts, m: the scope's tip starts in it
/// on the guide's axis (a fillet that would eat into it is shrunk).
pub const MIN_CANAL_STRAIGHT_M: f64 = 0.015;
/// Rectum 12..15 cm (Gray's Anatomy, 41st ed., ch. 66), to 18 cm including the rectosigmoid
/// junction (uncertain upper bound).
pub const RECTUM_LENGTH_M: Range = Range::new(
    0.12,
    0.18,
    "Gray's Anatomy 41st ed. (12-15 cm); upper bound uncertain",
);
/// Sigmoid colon 25..40 cm in anatomy texts (Gray's); redundant sigmoids at CTC reach about
/// 60 cm (uncertain upper bound: Khashab 2009 report the sigmoid as the most variable segment).
pub const SIGMOID_LENGTH_M: Range = Range::new(
    0.25,
    0.60,
    "Gray's 25-40 cm; redundant sigmoid to 60 cm (uncertain)",
);
/// Redundancy of the sigmoid: its arc length over the straight distance between its ends
/// (dimensionless; derived from the length and the pelvic span, uncertain).
pub const SIGMOID_REDUNDANCY: Range = Range::new(
    1.2,
    6.0,
    "derived: sigmoid length / pelvic span (uncertain)",
);
/// Descending colon about 25 cm (Gray's), 20..30 cm (uncertain spread).
pub const DESCENDING_LENGTH_M: Range =
    Range::new(0.20, 0.30, "Gray's about 25 cm; spread uncertain");
/// Transverse colon 40..60 cm, the longest and most mobile segment, longer in women and older
/// adults (Saunders BP et al., Gastrointest Endosc 43:124-126 (1996); Khashab 2009); bounds
/// uncertain.
pub const TRANSVERSE_LENGTH_M: Range = Range::new(
    0.35,
    0.65,
    "Saunders 1996, Khashab 2009 (longest segment); bounds uncertain",
);
/// Ascending colon 12..20 cm (Gray's: about 15 cm; spread uncertain).
pub const ASCENDING_LENGTH_M: Range =
    Range::new(0.12, 0.20, "Gray's about 15 cm; spread uncertain");
/// Caecum about 6 cm long (Gray's), 5..8 cm (uncertain spread).
pub const CAECUM_LENGTH_M: Range = Range::new(0.05, 0.08, "Gray's about 6 cm; spread uncertain");
/// Height of the splenic flexure above the anal verge, along the body axis (uncertain: the
/// flexure lies at the 10th-11th rib, Gray's; derived from the segment lengths).
/// Derived from the cited lengths: rectum (0.12..0.18) + rise of the sigmoid-descending junction
/// (0.02..0.08) + descending colon (0.20..0.30) + the flexure's fillet and 2 cm margin (up to
/// about 0.2 m for an acute 60 mm flexure), so 0.34..0.76 m; the bounds are widened to
/// 0.30..0.85 m and are not a measured distribution.
pub const SPLENIC_HEIGHT_M: Range = Range::new(
    0.30,
    0.85,
    "Gray's (10th-11th rib); derived from the segment lengths, uncertain",
);
/// The hepatic flexure lies lower than the splenic one (Gray's): drop 0..10 cm (uncertain).
pub const HEPATIC_DROP_M: Range = Range::new(
    0.0,
    0.10,
    "Gray's (hepatic below splenic); amount uncertain",
);
/// Interior angle of the splenic flexure between the descending and the transverse colon:
/// often acute (Khashab 2009: 10.9 +- 2.4 acute-angle flexures per colon); 40..100 degrees
/// (uncertain).
pub const SPLENIC_ANGLE_DEG: Range = Range::new(
    40.0,
    100.0,
    "Khashab 2009 (acute flexures common); bounds uncertain",
);
/// Interior angle of the hepatic flexure, 50..110 degrees (uncertain; usually less acute than
/// the splenic flexure).
pub const HEPATIC_ANGLE_DEG: Range = Range::new(
    50.0,
    110.0,
    "uncertain (less acute than the splenic flexure)",
);
/// Sag of the transverse colon below the lower flexure, 0..25 cm (it may reach the pelvis,
/// especially in women: Saunders 1996; bounds uncertain).
pub const TRANSVERSE_SAG_M: Range = Range::new(
    0.0,
    0.25,
    "Saunders 1996 (ptotic transverse colon); bounds uncertain",
);
/// Lumen diameter 30..60 mm (distended colon at CTC; caecum the widest, sigmoid and
/// descending the narrowest: Horton KM, Fishman EK, RadioGraphics 2000; caecum < 9 cm and
/// transverse < 6 cm are the upper limits of normal). Per segment within this range below.
pub const DIAMETER_M: Range = Range::new(
    0.030,
    0.060,
    "CTC distended lumen 30-60 mm (issue 20); per-segment split uncertain",
);
/// Haustral fold depth (radial height) 2..6 mm (uncertain; the built-in Task 3 uses 3 mm).
pub const FOLD_DEPTH_M: Range =
    Range::new(0.002, 0.006, "uncertain (semilunar folds, anatomy texts)");
/// Haustral fold spacing 2..5 cm (uncertain: haustra are a few centimetres apart).
pub const FOLD_SPACING_M: Range = Range::new(0.02, 0.05, "uncertain (haustra a few cm apart)");
/// Axial width of a fold, 8..15 mm (uncertain).
pub const FOLD_WIDTH_M: Range = Range::new(0.008, 0.015, "uncertain");

/// Smallest centreline bend radius over the local lumen radius the swept-ring mesh accepts:
/// the rings cross at R = r; at 1.2 r the inner wall keeps 1/6 of the ring spacing (4 mm rings,
/// 0.7 mm on the inner wall), so its triangles stay oriented and non-degenerate.
pub const MIN_BEND_OVER_RADIUS: f64 = 1.2;
/// Fillet radius of the two flexures over the local lumen radius. Uncertain: no CT-colonography
/// morphometry of centreline curvature was at hand. Acute flexures are tighter in vivo (R < r,
/// the inner wall folded), which the rigid mesh cannot represent; the lower bound is the mesh's
/// limit with a margin, not anatomy.
pub const FLEXURE_BEND_OVER_RADIUS: Range = Range::new(
    1.25,
    2.0,
    "uncertain (acute flexures are tighter in vivo; lower bound = the rigid mesh's limit)",
);
/// Fillet radius of the rectosigmoid, sigmoid and sigmoid-descending corners over the lumen
/// radius (uncertain).
pub const SIGMOID_BEND_OVER_RADIUS: Range = Range::new(1.5, 3.0, "uncertain");
/// Fillet radius of the transverse colon's sag corners over the lumen radius (uncertain: the
/// hanging transverse colon curves gently).
pub const SAG_BEND_OVER_RADIUS: Range = Range::new(2.0, 4.0, "uncertain");
/// Fillet radius of the anorectal junction over the rectum's radius (uncertain: the
/// puborectalis sling makes it a kink in vivo, which the rigid mesh cannot hold; the lower
/// bound is the mesh's limit, as for the flexures).
pub const ANORECTAL_BEND_OVER_RADIUS: Range = Range::new(
    1.25,
    2.0,
    "uncertain (a kink in vivo; lower bound = the rigid mesh's limit)",
);
/// Radius of the sacral curve, where the rectum, lying in the sacral hollow, turns from the
/// anorectal junction back to run cranially, m. Derived: the sacrum of a post-mortem CT study
/// of 29 adults (Korean population, 3-D reconstructions) has a median length of 118.6 mm and a
/// curvature index of 0.92, which for a circular arc (index = chord / arc) is a radius of about
/// 85 mm over about 80 degrees; the spread is uncertain. (It replaced a guess of 1.5-3 rectal
/// radii: docs/benchmark.md.)
pub const SACRAL_CURVE_RADIUS_M: Range = Range::new(
    0.06,
    0.11,
    "derived from a PMCT sacrum (median length 118.6 mm, curvature index 0.92): R ~ 85 mm; spread uncertain",
);

/// A segment of the colon.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Segment {
    /// Anal canal, from the anal verge to the anorectal junction (held by the sphincters and
    /// the levator ani, fixed).
    AnalCanal,
    /// Rectum (extraperitoneal, fixed).
    Rectum,
    /// Sigmoid colon (long mesentery, mobile; where loops form).
    Sigmoid,
    /// Descending colon (retroperitoneal, fixed).
    Descending,
    /// Splenic flexure (held by the phrenicocolic ligament).
    SplenicFlexure,
    /// Transverse colon (transverse mesocolon, mobile).
    Transverse,
    /// Hepatic flexure.
    HepaticFlexure,
    /// Ascending colon (retroperitoneal, fixed).
    Ascending,
    /// Caecum (the goal; mobile in some adults).
    Caecum,
}

impl Segment {
    /// All segments, anal verge first.
    pub const ALL: [Segment; 9] = [
        Segment::AnalCanal,
        Segment::Rectum,
        Segment::Sigmoid,
        Segment::Descending,
        Segment::SplenicFlexure,
        Segment::Transverse,
        Segment::HepaticFlexure,
        Segment::Ascending,
        Segment::Caecum,
    ];

    /// The segment's diameter range (within [`DIAMETER_M`]; per-segment split uncertain,
    /// ordered as Horton and Fishman: caecum widest, sigmoid narrowest).
    pub fn diameter_range(self) -> Range {
        let (lo, hi) = match self {
            Segment::AnalCanal => return ANAL_CANAL_DIAMETER_M,
            Segment::Rectum => (0.035, 0.050),
            Segment::Sigmoid => (0.030, 0.045),
            Segment::Descending => (0.030, 0.050),
            Segment::SplenicFlexure | Segment::Transverse | Segment::HepaticFlexure => {
                (0.035, 0.060)
            }
            Segment::Ascending => (0.040, 0.060),
            Segment::Caecum => (0.045, 0.060),
        };
        Range::new(lo, hi, DIAMETER_M.source)
    }

    /// How far the mesentery lets the segment move sideways from its rest position, in m
    /// (uncertain: retroperitoneal segments are fixed, the sigmoid and transverse colon hang on
    /// a mesentery several centimetres long, Gray's; the caecum is mobile in a minority).
    pub fn mobility_range(self) -> Range {
        let (lo, hi) = match self {
            Segment::AnalCanal => (0.0, 0.0),
            Segment::Rectum => (0.0, 0.005),
            Segment::Sigmoid => (0.04, 0.12),
            Segment::Descending | Segment::Ascending => (0.0, 0.01),
            Segment::SplenicFlexure | Segment::HepaticFlexure => (0.0, 0.02),
            Segment::Transverse => (0.04, 0.12),
            Segment::Caecum => (0.0, 0.04),
        };
        Range::new(lo, hi, "Gray's (peritoneal attachments); amounts uncertain")
    }

    /// The kebab-case name.
    pub fn name(self) -> &'static str {
        match self {
            Segment::AnalCanal => "anal-canal",
            Segment::Rectum => "rectum",
            Segment::Sigmoid => "sigmoid",
            Segment::Descending => "descending",
            Segment::SplenicFlexure => "splenic-flexure",
            Segment::Transverse => "transverse",
            Segment::HepaticFlexure => "hepatic-flexure",
            Segment::Ascending => "ascending",
            Segment::Caecum => "caecum",
        }
    }
}

/// The push under which a segment reaches its drawn mobility, in N: the reference of
/// [`MESENTERIC_TETHER_N_PER_M2`] (4 N displace a 0.4 m sigmoid by 0.1 m, within the pushing
/// forces measured in vivo, below 10 N 95 % of the time, doi 10.1067/mge.2000.107218), so a
/// sigmoid drawn with that length and mobility gets exactly that tether.
pub const MOBILITY_REFERENCE_FORCE_N: f64 = MESENTERIC_TETHER_N_PER_M2 * 0.4 * 0.1;

/// One labelled span of the centreline.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SegmentSpan {
    /// Which segment.
    pub segment: Segment,
    /// Arc length where it starts, m.
    pub s_start_m: f64,
    /// Arc length where it ends, m.
    pub s_end_m: f64,
    /// Lumen diameter of the segment (before folds), m.
    pub diameter_m: f64,
    /// Sideways mobility the mesentery allows, m.
    pub mobility_m: f64,
}

/// The measured shape of a generated anatomy (every field is measured on the generated
/// centreline, not the drawn target, so the test checks what the phantom really is).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AnatomyShape {
    /// Centreline length, anal verge to the caecal pole, m.
    pub total_length_m: f64,
    /// Anal canal, from the verge to the anorectal junction (the bend's midpoint), m.
    pub anal_canal_length_m: f64,
    /// Straight anal canal on the entry axis before the anorectal bend starts, m.
    pub anal_canal_straight_m: f64,
    /// Interior anorectal angle: between the entry axis and the rectum's direction after the
    /// anorectal bend, degrees.
    pub anorectal_angle_deg: f64,
    /// Rectum length, anorectal junction to the rectosigmoid, m.
    pub rectum_length_m: f64,
    /// Sigmoid length, m.
    pub sigmoid_length_m: f64,
    /// Sigmoid arc length over the distance between its ends.
    pub sigmoid_redundancy: f64,
    /// Descending colon length, m.
    pub descending_length_m: f64,
    /// Transverse colon length (between the flexures' ends), m.
    pub transverse_length_m: f64,
    /// Ascending colon length, m.
    pub ascending_length_m: f64,
    /// Caecum length, m.
    pub caecum_length_m: f64,
    /// Height of the splenic flexure's apex above the anal verge, m.
    pub splenic_height_m: f64,
    /// Height of the hepatic flexure's apex, m.
    pub hepatic_height_m: f64,
    /// Interior angle of the splenic flexure, degrees.
    pub splenic_angle_deg: f64,
    /// Interior angle of the hepatic flexure, degrees.
    pub hepatic_angle_deg: f64,
    /// Lowest point of the transverse colon below the lower flexure apex, m.
    pub transverse_sag_m: f64,
    /// Fold depth, m.
    pub fold_depth_m: f64,
    /// Fold spacing, m.
    pub fold_spacing_m: f64,
    /// Smallest bend radius of the centreline over the local lumen radius.
    pub min_bend_over_radius: f64,
    /// A difficulty score for plots: total turning of the centreline in units of 360 degrees
    /// (a straight tube is 0; loops and acute flexures add).
    pub turning_turns: f64,
}

/// A generated colon.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Anatomy {
    /// Index of the anatomy in the benchmark.
    pub index: usize,
    /// The generator parameters of the phantom (closed at the caecum).
    pub generator: GeneratorConfig,
    /// Segment labels by arc length, anal verge first, covering [0, total length].
    pub segments: Vec<SegmentSpan>,
    /// The measured shape.
    pub shape: AnatomyShape,
    /// Draws it took to get a geometrically valid lumen (1 = the first).
    pub attempts: u32,
}

/// Why no anatomy could be generated.
#[derive(Debug, thiserror::Error)]
#[error("anatomy {index}: no valid colon in {attempts} draws (last: {last})")]
pub struct AnatomyError {
    /// The anatomy's index.
    pub index: usize,
    /// Draws made.
    pub attempts: u32,
    /// Why the last draw was rejected.
    pub last: String,
}

type P3 = [f64; 3];

fn sub(a: P3, b: P3) -> P3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn dot(a: P3, b: P3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn norm(a: P3) -> f64 {
    dot(a, a).sqrt()
}
fn angle_deg(a: P3, b: P3) -> f64 {
    (dot(a, b) / (norm(a) * norm(b)))
        .clamp(-1.0, 1.0)
        .acos()
        .to_degrees()
}

/// The uniform Catmull-Rom spline through `ctrl`, 64 samples per piece, as
/// `Phantom::generate` samples it; returns the dense points and the index of each control
/// point among them.
fn spline(ctrl: &[P3]) -> (Vec<P3>, Vec<usize>) {
    let n = ctrl.len();
    let sub_steps = 64;
    let mut dense = Vec::with_capacity((n - 1) * sub_steps + 1);
    let mut at = Vec::with_capacity(n);
    for i in 0..n - 1 {
        let ext = |a: P3, b: P3| [2.0 * a[0] - b[0], 2.0 * a[1] - b[1], 2.0 * a[2] - b[2]];
        let p0 = if i == 0 {
            ext(ctrl[0], ctrl[1])
        } else {
            ctrl[i - 1]
        };
        let (p1, p2) = (ctrl[i], ctrl[i + 1]);
        let p3 = if i + 2 < n {
            ctrl[i + 2]
        } else {
            ext(ctrl[n - 1], ctrl[n - 2])
        };
        at.push(dense.len());
        for k in 0..sub_steps {
            let t = k as f64 / sub_steps as f64;
            let (t2, t3) = (t * t, t * t * t);
            let mut p = [0.0; 3];
            for d in 0..3 {
                p[d] = 0.5
                    * (2.0 * p1[d]
                        + (-p0[d] + p2[d]) * t
                        + (2.0 * p0[d] - 5.0 * p1[d] + 4.0 * p2[d] - p3[d]) * t2
                        + (-p0[d] + 3.0 * p1[d] - 3.0 * p2[d] + p3[d]) * t3);
            }
            dense.push(p);
        }
    }
    at.push(dense.len());
    dense.push(ctrl[n - 1]);
    (dense, at)
}

fn arc_lengths(p: &[P3]) -> Vec<f64> {
    let mut s = vec![0.0; p.len()];
    for i in 1..p.len() {
        s[i] = s[i - 1] + norm(sub(p[i], p[i - 1]));
    }
    s
}

/// The drawn (target) parameters of one anatomy.
struct Draw {
    /// Anal canal, verge to the anorectal junction, m.
    canal: f64,
    /// Interior anorectal angle, degrees.
    anorectal_angle: f64,
    /// Straight rectum between the anorectal and the sacral fillets, m.
    sacral_straight: f64,
    rectum: f64,
    sigmoid: f64,
    descending: f64,
    transverse: f64,
    ascending: f64,
    caecum: f64,
    hepatic_drop: f64,
    splenic_angle: f64,
    hepatic_angle: f64,
    left_x: f64,
    right_x: f64,
    sigmoid_rise: f64,
    /// Lateral position of the sigmoid loop's first limb (+x: across the midline), m.
    sigmoid_x: f64,
    /// Anterior offset of the sigmoid loop, m.
    sigmoid_y: f64,
    anterior: f64,
    diameters: [f64; 9],
    mobility: [f64; 9],
    /// Fillet radii over the lumen radius (the sacral curve's in metres): anorectal, sacral,
    /// rectosigmoid, three sigmoid corners, sigmoid-descending, splenic, two sag corners,
    /// hepatic.
    bend: [f64; 11],
    folds: FoldConfig,
}

/// Flexure span either side of its fillet arc, m (uncertain: where a flexure ends is a
/// convention).
const FLEXURE_MARGIN_M: f64 = 0.02;
/// Spacing of the centreline samples handed to the phantom generator, m.
const SAMPLE_M: f64 = 0.005;

fn add(a: P3, b: P3) -> P3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
fn scale(a: P3, k: f64) -> P3 {
    [a[0] * k, a[1] * k, a[2] * k]
}
fn cross(a: P3, b: P3) -> P3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
fn unit(a: P3) -> P3 {
    scale(a, 1.0 / norm(a))
}

/// A polyline through `w` whose interior corners are rounded by circular arcs of radius
/// `radius[i]` (tangent to both legs), sampled about every `ds`. A corner whose tangent legs
/// (`R tan(turn / 2)`) do not fit its segments gets them scaled down to fit, so its radius
/// shrinks; `radius` is updated to the radii used. Returns the samples and, per waypoint, the
/// arc length of its arc's midpoint and the arc's length (0 and the total at the ends).
fn fillet_path(w: &[P3], radius: &mut [f64], ds: f64) -> (Vec<P3>, Vec<f64>, Vec<f64>) {
    let n = w.len();
    let mut turn = vec![0.0; n];
    let mut leg = vec![0.0; n];
    for i in 1..n - 1 {
        let (u, v) = (sub(w[i], w[i - 1]), sub(w[i + 1], w[i]));
        turn[i] = angle_deg(u, v).to_radians();
        leg[i] = radius[i] * (0.5 * turn[i]).tan();
    }
    let mut fit = vec![1.0f64; n];
    for i in 0..n - 1 {
        let seg = norm(sub(w[i + 1], w[i]));
        let need = leg[i] + leg[i + 1];
        if need > seg {
            let k = seg / need;
            fit[i] = fit[i].min(k);
            fit[i + 1] = fit[i + 1].min(k);
        }
    }
    for i in 1..n - 1 {
        if fit[i] < 1.0 && turn[i] > 1e-12 {
            leg[i] *= fit[i];
            radius[i] = leg[i] / (0.5 * turn[i]).tan();
        }
    }
    let mut pts = vec![w[0]];
    let mut s_mid = vec![0.0; n];
    let mut arc_len = vec![0.0; n];
    let mut s = 0.0;
    let mut cur = w[0];
    let line_to = |pts: &mut Vec<P3>, cur: &mut P3, s: &mut f64, q: P3| {
        let d = norm(sub(q, *cur));
        let m = ((d / ds).ceil() as usize).max(1);
        for k in 1..=m {
            pts.push(add(*cur, scale(sub(q, *cur), k as f64 / m as f64)));
        }
        *s += d;
        *cur = q;
    };
    for i in 1..n - 1 {
        let u = unit(sub(w[i], w[i - 1]));
        let v = unit(sub(w[i + 1], w[i]));
        let p0 = sub(w[i], scale(u, leg[i]));
        line_to(&mut pts, &mut cur, &mut s, p0);
        if turn[i] < 1e-9 || leg[i] <= 0.0 {
            s_mid[i] = s;
            continue;
        }
        let p1 = add(w[i], scale(v, leg[i]));
        let centre = add(
            w[i],
            scale(unit(sub(v, u)), radius[i] / (0.5 * turn[i]).cos()),
        );
        let e0 = sub(p0, centre);
        let axis = unit(cross(e0, sub(p1, centre)));
        let arc = radius[i] * turn[i];
        let m = ((arc / ds).ceil() as usize).max(1);
        for k in 1..m {
            let t = turn[i] * k as f64 / m as f64;
            pts.push(add(
                centre,
                add(scale(e0, t.cos()), scale(cross(axis, e0), t.sin())),
            ));
        }
        pts.push(p1);
        s_mid[i] = s + 0.5 * arc;
        arc_len[i] = arc;
        s += arc;
        cur = p1;
    }
    line_to(&mut pts, &mut cur, &mut s, w[n - 1]);
    s_mid[n - 1] = s;
    (pts, s_mid, arc_len)
}

/// The laid-out centreline of a draw: samples, the arc lengths of the 10 segment boundaries
/// (verge, anorectal junction, rectosigmoid, sigmoid-descending, splenic flexure start and
/// end, hepatic flexure start and end, caecum, caecal pole) along the fillet path, the fillet
/// radii used and the lumen radius at each corner.
struct Layout {
    ctrl: Vec<P3>,
    bounds_s: [f64; 10],
    radii: Vec<f64>,
    lumen_r: Vec<f64>,
}

/// The anorectal corner of a draw: the fillet radius (over the rectum's radius, shrunk so
/// that the canal keeps [`MIN_CANAL_STRAIGHT_M`] of straight before the bend) and the height
/// of the corner point on the entry axis that puts the bend's midpoint (the anorectal
/// junction) at the drawn canal length. `None` when the shrunk fillet is under the mesh's
/// limit.
fn anorectal_corner(d: &Draw) -> Option<(f64, f64)> {
    let r_rect = 0.5 * d.diameters[1];
    let turn = (180.0 - d.anorectal_angle).to_radians();
    let cap = (d.canal - MIN_CANAL_STRAIGHT_M) / (0.5 * turn);
    let radius = (d.bend[0] * r_rect).min(cap);
    if radius < ANORECTAL_BEND_OVER_RADIUS.lo * r_rect {
        return None;
    }
    let z = d.canal + radius * (0.5 * turn).tan() - radius * 0.5 * turn;
    Some((radius, z))
}

/// Lays out the draw with sigmoid loop height `h` (its redundancy) and transverse sag `sag`
/// below the flexures' exits; `dz_rectum`, `dz_splenic` and `dz_caecum` move the
/// rectosigmoid, the splenic flexure and the caecal pole so that the rectum and the
/// descending and ascending colon get their drawn lengths.
///
/// The way in: the anal canal lies on the entry axis (+z, the guide's axis) and turns at the
/// anorectal junction towards the sacrum (-y, posterior), by 180 degrees less the anorectal
/// angle; the rectum then curves back along the sacral hollow to run cranially up to the
/// rectosigmoid (Barleben and Mills 2010).
#[allow(clippy::too_many_arguments)]
fn layout(
    d: &Draw,
    h: f64,
    sag: f64,
    dz_rectum: f64,
    dz_splenic: f64,
    dz_caecum: f64,
    ds: f64,
) -> Layout {
    let r = |i: usize| 0.5 * d.diameters[i];
    let (r_ar, z_ar) =
        anorectal_corner(d).unwrap_or((ANORECTAL_BEND_OVER_RADIUS.lo * r(1), d.canal));
    let turn = (180.0 - d.anorectal_angle).to_radians();
    // The posterior leg between the anorectal and the sacral corner holds both fillets and
    // `sacral_straight` of straight rectum. The canal's axis stands for the body's long axis
    // (in vivo it points towards the umbilicus, tilted anteriorly from it: not modelled).
    let r_sc = d.bend[1];
    let leg_len = r_ar * (0.5 * turn).tan() + r_sc * (0.5 * turn).tan() + d.sacral_straight;
    let c_ar = [0.0, 0.0, z_ar];
    let c_sc = [0.0, -leg_len * turn.sin(), z_ar + leg_len * turn.cos()];
    let y_r = c_sc[1];
    let zr = z_ar + d.rectum + dz_rectum;
    let z_sd = zr + d.sigmoid_rise;
    let (xl, xr, y) = (-d.left_x, d.right_x, d.anterior);
    let (ts, th) = (d.splenic_angle.to_radians(), d.hepatic_angle.to_radians());
    let z_s = z_sd + d.descending + dz_splenic;
    let z_h = z_s - d.hepatic_drop;
    let cs = [xl, 0.5 * y, z_s];
    let ch = [xr, 0.5 * y, z_h];
    // The flexure's exit leg, long enough for its fillet plus 3 cm, at the drawn interior
    // angle to the vertical colon.
    let (rfs, rfh) = (d.bend[7] * r(4), d.bend[10] * r(6));
    let ls = rfs * (0.5 * (std::f64::consts::PI - ts)).tan() + 0.03;
    let lh = rfh * (0.5 * (std::f64::consts::PI - th)).tan() + 0.03;
    let mut es = add(cs, [ls * ts.sin(), 0.0, -ls * ts.cos()]);
    es[1] = y;
    let mut eh = add(ch, [-lh * th.sin(), 0.0, -lh * th.cos()]);
    eh[1] = y;
    let low = es[2].min(eh[2]) - 0.03 - sag;
    let span = xr - xl;
    let m1 = [xl + 0.3 * span, y + 0.04, low];
    let m2 = [xr - 0.3 * span, y + 0.04, low];
    let sy = d.sigmoid_y;
    let w: Vec<P3> = vec![
        [0.0, 0.0, 0.0],
        c_ar,
        c_sc,
        [0.0, y_r, zr],
        [d.sigmoid_x, sy, zr + h],
        [xl + 0.05, sy, zr + h],
        [xl + 0.06, 0.6 * sy, z_sd - 0.03],
        [xl, 0.0, z_sd],
        cs,
        es,
        m1,
        m2,
        eh,
        ch,
        [xr, 0.0, z_h - d.ascending - d.caecum + dz_caecum],
    ];
    // Lumen radius at each corner (the segment it lies in; the anorectal corner takes the
    // rectum's, the wider side of the junction).
    let lumen_r = vec![
        r(0),
        r(1),
        r(1),
        r(1),
        r(2),
        r(2),
        r(2),
        r(2),
        r(4),
        r(5),
        r(5),
        r(5),
        r(5),
        r(6),
        r(8),
    ];
    let mut radii = vec![
        0.0,
        r_ar,
        r_sc,
        d.bend[2] * r(1),
        d.bend[3] * r(2),
        d.bend[4] * r(2),
        d.bend[5] * r(2),
        d.bend[6] * r(2),
        rfs,
        d.bend[8] * r(5),
        d.bend[9] * r(5),
        d.bend[8] * r(5),
        d.bend[9] * r(5),
        rfh,
        0.0,
    ];
    let (ctrl, mid, arc) = fillet_path(&w, &mut radii, ds);
    let total = mid[14];
    let bounds_s = [
        0.0,
        mid[1],
        mid[3],
        mid[7],
        mid[8] - 0.5 * arc[8] - FLEXURE_MARGIN_M,
        mid[8] + 0.5 * arc[8] + FLEXURE_MARGIN_M,
        mid[13] - 0.5 * arc[13] - FLEXURE_MARGIN_M,
        mid[13] + 0.5 * arc[13] + FLEXURE_MARGIN_M,
        total - d.caecum,
        total,
    ];
    Layout {
        ctrl,
        bounds_s,
        radii,
        lumen_r,
    }
}

/// Solves the free parameters of a draw (sigmoid loop height and transverse sag by bisection,
/// the two vertical colons' ends by fixed-point correction) for the drawn lengths and lays it
/// out at the sample spacing.
fn solve(d: &Draw) -> Layout {
    let coarse = 0.05;
    let (mut h, mut sag) = (0.1, 0.05);
    let (mut dz_r, mut dz_s, mut dz_c) = (0.0, 0.0, 0.0);
    for _ in 0..4 {
        h = bisect(0.02, 0.4, d.sigmoid, |v| {
            let b = layout(d, v, sag, dz_r, dz_s, dz_c, coarse).bounds_s;
            b[3] - b[2]
        });
        sag = bisect(0.0, 0.4, d.transverse, |v| {
            let b = layout(d, h, v, dz_r, dz_s, dz_c, coarse).bounds_s;
            b[6] - b[5]
        });
        let b = layout(d, h, sag, dz_r, dz_s, dz_c, coarse).bounds_s;
        dz_r += d.rectum - (b[2] - b[1]);
        dz_s += d.descending - (b[4] - b[3]);
        dz_c += d.ascending - (b[8] - b[7]);
    }
    layout(d, h, sag, dz_r, dz_s, dz_c, SAMPLE_M)
}

fn measure(ctrl: &[P3]) -> (Vec<P3>, Vec<f64>, Vec<usize>) {
    let (p, at) = spline(ctrl);
    let s = arc_lengths(&p);
    (p, s, at)
}

fn bisect(lo: f64, hi: f64, target: f64, f: impl Fn(f64) -> f64) -> f64 {
    let (mut lo, mut hi) = (lo, hi);
    if f(lo) >= target {
        return lo;
    }
    if f(hi) <= target {
        return hi;
    }
    for _ in 0..40 {
        let m = 0.5 * (lo + hi);
        if f(m) < target {
            lo = m;
        } else {
            hi = m;
        }
    }
    0.5 * (lo + hi)
}

impl Anatomy {
    /// Generates anatomy `index` from the stream `anatomy/<index>` of `seed` (deterministic).
    pub fn generate(seed: u64, index: usize) -> Result<Anatomy, AnatomyError> {
        let mut rng = SimRng::new(seed).fork(&format!("anatomy/{index}"));
        let mut last = String::new();
        let max_attempts = 400;
        for attempt in 1..=max_attempts {
            match Self::try_draw(&mut rng, index) {
                Ok(mut a) => {
                    a.attempts = attempt;
                    return Ok(a);
                }
                Err(e) => last = e,
            }
        }
        Err(AnatomyError {
            index,
            attempts: max_attempts,
            last,
        })
    }

    fn try_draw(rng: &mut SimRng, index: usize) -> Result<Anatomy, String> {
        let mut diameters = [0.0; 9];
        let mut mobility = [0.0; 9];
        for (i, seg) in Segment::ALL.iter().enumerate() {
            diameters[i] = seg.diameter_range().draw(rng);
            mobility[i] = seg.mobility_range().draw(rng);
        }
        let d = Draw {
            canal: ANAL_CANAL_LENGTH_M.draw(rng),
            anorectal_angle: ANORECTAL_ANGLE_DEG.draw(rng),
            // Straight rectum in the sacral hollow between its two bends, 0..1 cm (uncertain).
            sacral_straight: rng.range(0.0, 0.01),
            rectum: RECTUM_LENGTH_M.draw(rng),
            sigmoid: SIGMOID_LENGTH_M.draw(rng),
            descending: DESCENDING_LENGTH_M.draw(rng),
            transverse: TRANSVERSE_LENGTH_M.draw(rng),
            ascending: ASCENDING_LENGTH_M.draw(rng),
            caecum: CAECUM_LENGTH_M.draw(rng),
            hepatic_drop: HEPATIC_DROP_M.draw(rng),
            splenic_angle: SPLENIC_ANGLE_DEG.draw(rng),
            hepatic_angle: HEPATIC_ANGLE_DEG.draw(rng),
            // Half-widths of the abdomen at the colon's lateral segments (uncertain: an adult
            // abdomen is about 30 cm wide).
            left_x: rng.range(0.12, 0.17),
            right_x: rng.range(0.12, 0.17),
            // Rise of the sigmoid-descending junction above the rectosigmoid (uncertain).
            sigmoid_rise: rng.range(0.02, 0.08),
            // The sigmoid loop: its first limb 0..6 cm across the midline, 0..5 cm anterior
            // (uncertain: the sigmoid hangs on its mesentery in the pelvis).
            sigmoid_x: rng.range(0.0, 0.06),
            sigmoid_y: rng.range(0.0, 0.05),
            // Anterior offset of the transverse colon, 6..10 cm, its sag 4 cm further (uncertain:
            // the transverse colon hangs in front of the small bowel and the sigmoid).
            anterior: rng.range(0.06, 0.10),
            diameters,
            mobility,
            bend: [
                ANORECTAL_BEND_OVER_RADIUS.draw(rng),
                SACRAL_CURVE_RADIUS_M.draw(rng),
                SIGMOID_BEND_OVER_RADIUS.draw(rng),
                SIGMOID_BEND_OVER_RADIUS.draw(rng),
                SIGMOID_BEND_OVER_RADIUS.draw(rng),
                SIGMOID_BEND_OVER_RADIUS.draw(rng),
                SIGMOID_BEND_OVER_RADIUS.draw(rng),
                FLEXURE_BEND_OVER_RADIUS.draw(rng),
                SAG_BEND_OVER_RADIUS.draw(rng),
                SAG_BEND_OVER_RADIUS.draw(rng),
                FLEXURE_BEND_OVER_RADIUS.draw(rng),
            ],
            folds: FoldConfig {
                spacing_m: FOLD_SPACING_M.draw(rng),
                height_m: FOLD_DEPTH_M.draw(rng),
                width_m: FOLD_WIDTH_M.draw(rng),
            },
        };
        // The sigmoid loop's height, the transverse sag and the vertical colons' ends are
        // solved for the drawn lengths; boundaries are measured on the phantom's own spline
        // through the samples (the nearest sample to each boundary of the fillet path).
        if anorectal_corner(&d).is_none() {
            return Err(format!(
                "the anorectal fillet does not fit a {:.0} mm anal canal",
                d.canal * 1e3
            ));
        }
        let lay = solve(&d);
        let (p, s, at) = measure(&lay.ctrl);
        let path_s = arc_lengths(&lay.ctrl);
        let bidx: Vec<usize> = lay
            .bounds_s
            .iter()
            .map(|&b| {
                path_s
                    .iter()
                    .enumerate()
                    .min_by(|x, y| (x.1 - b).abs().total_cmp(&(y.1 - b).abs()))
                    .map(|(i, _)| i)
                    .unwrap_or(0)
            })
            .collect();
        let bounds: Vec<f64> = bidx.iter().map(|&i| s[at[i]]).collect();
        for (i, (&used, &lr)) in lay.radii.iter().zip(&lay.lumen_r).enumerate() {
            if used > 0.0 && used < MIN_BEND_OVER_RADIUS * lr {
                return Err(format!(
                    "corner {i}: its legs fit a fillet of only {:.2} lumen radii",
                    used / lr
                ));
            }
        }
        let total = bounds[9];
        let segments: Vec<SegmentSpan> = Segment::ALL
            .iter()
            .enumerate()
            .map(|(i, &segment)| SegmentSpan {
                segment,
                s_start_m: bounds[i],
                s_end_m: bounds[i + 1],
                diameter_m: d.diameters[i],
                mobility_m: d.mobility[i],
            })
            .collect();
        // Radius profile: each segment's radius, ramped linearly over 40 mm at the boundaries.
        let mut profile = Vec::new();
        for (i, g) in segments.iter().enumerate() {
            let r = 0.5 * g.diameter_m;
            let ramp = 0.02f64.min(0.25 * (g.s_end_m - g.s_start_m));
            let a0 = if i == 0 {
                g.s_start_m
            } else {
                g.s_start_m + ramp
            };
            let a1 = if i + 1 == segments.len() {
                g.s_end_m
            } else {
                g.s_end_m - ramp
            };
            profile.push([a0, r]);
            profile.push([a1, r]);
        }
        let radius_at = |sv: f64| -> f64 {
            if sv <= profile[0][0] {
                return profile[0][1];
            }
            for w in profile.windows(2) {
                if sv >= w[0][0] && sv <= w[1][0] {
                    let t = if w[1][0] > w[0][0] {
                        (sv - w[0][0]) / (w[1][0] - w[0][0])
                    } else {
                        0.0
                    };
                    return w[0][1] + t * (w[1][1] - w[0][1]);
                }
            }
            profile[profile.len() - 1][1]
        };
        // Validity: bends no tighter than MIN_BEND_OVER_RADIUS lumen radii and no two parts of
        // the tube closer
        // than their radii plus 10 mm (sampled every ~4 mm).
        let step = ((0.004 / (total / p.len() as f64)).round() as usize).max(1);
        let idx: Vec<usize> = (0..p.len()).step_by(step).collect();
        let w = 3;
        let mut min_bend_ratio = f64::INFINITY;
        let mut min_bend_s = 0.0;
        let mut turning = 0.0;
        for k in w..idx.len().saturating_sub(w) {
            let (i0, i1, i2) = (idx[k - w], idx[k], idx[k + w]);
            let u = sub(p[i1], p[i0]);
            let v = sub(p[i2], p[i1]);
            let ang = angle_deg(u, v).to_radians();
            let r = 0.5 * (norm(u) + norm(v)) / ang.max(1e-12);
            if r / radius_at(s[i1]) < min_bend_ratio {
                min_bend_ratio = r / radius_at(s[i1]);
                min_bend_s = s[i1];
            }
        }
        for k in 1..idx.len().saturating_sub(1) {
            let u = sub(p[idx[k]], p[idx[k - 1]]);
            let v = sub(p[idx[k + 1]], p[idx[k]]);
            turning += angle_deg(u, v);
        }
        if min_bend_ratio < MIN_BEND_OVER_RADIUS {
            let seg = bounds
                .iter()
                .filter(|&&b| b <= min_bend_s)
                .count()
                .saturating_sub(1)
                .min(8);
            return Err(format!(
                "a bend of {min_bend_ratio:.2} lumen radii in the {}",
                Segment::ALL[seg].name()
            ));
        }
        for (a_, &i) in idx.iter().enumerate() {
            for &j in &idx[a_ + 1..] {
                let (ri, rj) = (radius_at(s[i]), radius_at(s[j]));
                // Points along the same stretch of tube are near by construction.
                if s[j] - s[i] < 2.0 * (ri + rj) + 0.05 {
                    continue;
                }
                let dist = norm(sub(p[i], p[j]));
                if dist < ri + rj + 0.01 {
                    return Err(format!(
                        "the tube at s = {:.3} m touches itself at s = {:.3} m ({:.1} mm apart)",
                        s[i],
                        s[j],
                        dist * 1e3
                    ));
                }
            }
        }
        // Flexure apices: the highest point of each flexure span; interior angles between the
        // tangents at the span's ends (reversed incoming, outgoing).
        let top = |i: usize, j: usize| {
            (at[bidx[i]]..=at[bidx[j]])
                .map(|k| p[k][2])
                .fold(f64::NEG_INFINITY, f64::max)
        };
        let (splenic_h, hepatic_h) = (top(4, 5), top(6, 7));
        let sig_chord = norm(sub(p[at[bidx[3]]], p[at[bidx[2]]]));
        let low_flex = splenic_h.min(hepatic_h);
        let sag_m = low_flex
            - (at[bidx[5]]..=at[bidx[6]])
                .map(|k| p[k][2])
                .fold(f64::INFINITY, f64::min);
        let tangent = |k: usize| unit(sub(p[(k + 20).min(p.len() - 1)], p[k.saturating_sub(20)]));
        let interior =
            |i: usize, j: usize| angle_deg(scale(tangent(at[bidx[i]]), -1.0), tangent(at[bidx[j]]));
        // The way in, measured on the spline: the canal's straight stretch on the entry axis
        // (until the tangent leaves it by 1 degree) and the anorectal angle (180 degrees less
        // the largest turn away from the axis within 6 cm past the junction).
        let axis = [0.0, 0.0, 1.0];
        let off_axis = |k: usize| angle_deg(tangent(k), axis);
        let canal_straight = (0..p.len())
            .find(|&k| off_axis(k) > 1.0)
            .map(|k| s[k])
            .unwrap_or(0.0);
        let anorectal_angle = 180.0
            - (0..p.len())
                .take_while(|&k| s[k] <= bounds[1] + 0.06)
                .map(off_axis)
                .fold(0.0, f64::max);
        let shape = AnatomyShape {
            total_length_m: total,
            anal_canal_length_m: bounds[1],
            anal_canal_straight_m: canal_straight,
            anorectal_angle_deg: anorectal_angle,
            rectum_length_m: bounds[2] - bounds[1],
            sigmoid_length_m: bounds[3] - bounds[2],
            sigmoid_redundancy: (bounds[3] - bounds[2]) / sig_chord,
            descending_length_m: bounds[4] - bounds[3],
            transverse_length_m: bounds[6] - bounds[5],
            ascending_length_m: bounds[8] - bounds[7],
            caecum_length_m: bounds[9] - bounds[8],
            splenic_height_m: splenic_h,
            hepatic_height_m: hepatic_h,
            splenic_angle_deg: interior(4, 5),
            hepatic_angle_deg: interior(6, 7),
            transverse_sag_m: sag_m.max(0.0),
            fold_depth_m: d.folds.height_m,
            fold_spacing_m: d.folds.spacing_m,
            min_bend_over_radius: min_bend_ratio,
            turning_turns: turning / 360.0,
        };
        let checks: [(&str, f64, Range); 11] = [
            ("total length", shape.total_length_m, TOTAL_LENGTH_M),
            ("anal canal", shape.anal_canal_length_m, ANAL_CANAL_LENGTH_M),
            (
                "anorectal angle",
                shape.anorectal_angle_deg,
                ANORECTAL_ANGLE_DEG,
            ),
            ("rectum", shape.rectum_length_m, RECTUM_LENGTH_M),
            ("sigmoid", shape.sigmoid_length_m, SIGMOID_LENGTH_M),
            (
                "sigmoid redundancy",
                shape.sigmoid_redundancy,
                SIGMOID_REDUNDANCY,
            ),
            ("descending", shape.descending_length_m, DESCENDING_LENGTH_M),
            ("transverse", shape.transverse_length_m, TRANSVERSE_LENGTH_M),
            ("ascending", shape.ascending_length_m, ASCENDING_LENGTH_M),
            ("caecum", shape.caecum_length_m, CAECUM_LENGTH_M),
            ("splenic height", shape.splenic_height_m, SPLENIC_HEIGHT_M),
        ];
        for (name, v, r) in checks {
            if !r.contains(v) {
                return Err(format!("{name} {v:.3} outside [{}, {}]", r.lo, r.hi));
            }
        }
        if !TRANSVERSE_SAG_M.contains(shape.transverse_sag_m) {
            return Err(format!("transverse sag {:.3} m", shape.transverse_sag_m));
        }
        let generator = GeneratorConfig {
            centreline: lay.ctrl.clone(),
            radius_m: 0.5 * d.diameters[0],
            radius_profile: profile,
            folds: Some(d.folds),
            closed_end: true,
            ring_spacing_m: 0.004,
            ring_vertices: 40,
        };
        Ok(Anatomy {
            index,
            generator,
            segments,
            shape,
            attempts: 0,
        })
    }

    /// The compliant colon's segments for this anatomy (`tissue.segments`): each span's arc
    /// lengths, with the tether stiffness that lets the drawn mesentery mobility be reached
    /// under [`MOBILITY_REFERENCE_FORCE_N`] spread over the segment,
    /// k = F_ref / (mobility x length), at most the retroperitoneal value (a segment drawn
    /// with no mobility is fused, as the rectum, descending and ascending colon).
    pub fn tissue_segments(&self) -> Vec<TissueSegment> {
        self.segments
            .iter()
            .map(|g| {
                let length_m = (g.s_end_m - g.s_start_m).max(1e-6);
                let k = if g.mobility_m > 0.0 {
                    (MOBILITY_REFERENCE_FORCE_N / (g.mobility_m * length_m))
                        .min(RETROPERITONEAL_TETHER_N_PER_M2)
                } else {
                    RETROPERITONEAL_TETHER_N_PER_M2
                };
                TissueSegment {
                    label: g.segment.name().to_string(),
                    s_start_m: g.s_start_m,
                    s_end_m: g.s_end_m,
                    tether_stiffness_n_per_m2: k,
                    wall_stiffness_n_per_m: None,
                }
            })
            .collect()
    }

    /// How far the scope may start inserted: its tip in the straight anal canal, on the
    /// guide's axis, 5 mm short of the anorectal bend (and never more than `requested_m`).
    /// The scope starts at the anus and enters through the canal; a start further in, as the
    /// built-in tasks' 0.15 m, would put the straight shaft through the wall of the bend.
    pub fn initial_insertion_m(&self, requested_m: f64) -> f64 {
        (self.shape.anal_canal_straight_m - 0.005).clamp(0.0, requested_m.max(0.0))
    }

    /// The segment at arc length `s_m` (clamped to the ends).
    pub fn segment_at(&self, s_m: f64) -> Segment {
        self.segments
            .iter()
            .find(|g| s_m < g.s_end_m)
            .map(|g| g.segment)
            .unwrap_or(Segment::Caecum)
    }
}

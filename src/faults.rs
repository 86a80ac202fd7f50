//! Fault injection: the scenario's `[faults]` section and [`FaultyPlant`], a wrapper around
//! any [`Plant`] that implements [`FaultHooks`] (today the twin, in `endotwin run`; another
//! plant can take the hooks' defaults, see below) that injects the same seeded faults.
//!
//! Every fault has an episode schedule: one episode of `duration_s` at `start_s`, or, with
//! `rate_per_s > 0`, episodes of `duration_s` starting at random (a Poisson process from
//! `start_s` on) drawn from the named stream `faults.<name>` of the scenario seed. A fault with
//! `duration_s = 0` is off. The episodes are drawn once, when the wrapper is built, so a run is
//! reproducible from its seed.
//!
//! Where a fault is physical (wheel slip, motor stall) the wrapper asks the plant through
//! [`FaultHooks`] (the twin reduces the wheels' grip, or blocks the motor); a plant without the
//! hook gets the wrapper's emulation (a stalled axis's commands are replaced by zero; wheel
//! slip is not emulated).

use std::collections::VecDeque;
use std::ops::{Deref, DerefMut};

use endotwin_hal::{
    Camera, CameraFrame, DeviceError, FbgInterrogator, FbgSample, MotorCommand, MotorState, Motors,
    Stamp,
};
use endotwin_sim::rng::SimRng;
use endotwin_sim::twin::Twin;
use serde::{Deserialize, Serialize};

use crate::runner::{Plant, PlantError};

/// An episode schedule (the first three fields of every fault).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Schedule {
    /// Onset of the first (or only) episode, s.
    pub start_s: f64,
    /// Length of each episode, s; 0 = off.
    pub duration_s: f64,
    /// Random onsets per second after `start_s`; 0 = one scheduled episode.
    pub rate_per_s: f64,
}

impl Schedule {
    /// Whether the fault is on at all.
    pub fn enabled(&self) -> bool {
        self.duration_s > 0.0
    }

    /// The episodes as `[start, end)` in nanoseconds up to `horizon_ns`.
    pub fn episodes(&self, rng: &mut SimRng, horizon_ns: u64) -> Vec<(u64, u64)> {
        if !self.enabled() {
            return vec![];
        }
        let ns = |s: f64| Stamp::ns_from_seconds(s.max(0.0));
        let d = ns(self.duration_s);
        if self.rate_per_s <= 0.0 {
            let a = ns(self.start_s);
            return vec![(a, a.saturating_add(d))];
        }
        let mut out = vec![];
        let mut t = self.start_s.max(0.0);
        loop {
            // Exponential gaps: -ln(1 - u) / rate.
            t += -(1.0 - rng.uniform()).ln() / self.rate_per_s;
            let a = ns(t);
            if a > horizon_ns || out.len() > 100_000 {
                break;
            }
            out.push((a, a.saturating_add(d)));
            t += self.duration_s;
        }
        out
    }
}

macro_rules! fault {
    ($(#[$m:meta])* $name:ident { $($(#[$fm:meta])* $f:ident : $t:ty = $d:expr),* $(,)? }) => {
        $(#[$m])*
        #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
        #[serde(default, deny_unknown_fields)]
        pub struct $name {
            #[doc = doc_of!("faults.*.start_s")]
            pub start_s: f64,
            #[doc = doc_of!("faults.*.duration_s")]
            pub duration_s: f64,
            #[doc = doc_of!("faults.*.rate_per_s")]
            pub rate_per_s: f64,
            $($(#[$fm])* pub $f: $t,)*
        }
        impl Default for $name {
            fn default() -> Self {
                Self { start_s: 0.0, duration_s: 0.0, rate_per_s: 0.0, $($f: $d,)* }
            }
        }
        impl $name {
            /// The episode schedule.
            pub fn schedule(&self) -> Schedule {
                Schedule { start_s: self.start_s, duration_s: self.duration_s, rate_per_s: self.rate_per_s }
            }
        }
    };
}

fault!(
    #[doc = doc_of!("faults.camera_drop")]
    CameraDrop {
        #[doc = doc_of!("faults.camera_drop.probability")]
        probability: f64 = 1.0,
    }
);
fault!(
    #[doc = doc_of!("faults.camera_freeze")]
    CameraFreeze {}
);
fault!(
    #[doc = doc_of!("faults.camera_blackout")]
    CameraBlackout {}
);
fault!(
    #[doc = doc_of!("faults.camera_saturation")]
    CameraSaturation {
        #[doc = doc_of!("faults.camera_saturation.fraction")]
        fraction: f64 = 0.9,
    }
);
fault!(
    #[doc = doc_of!("faults.fbg_dropout")]
    FbgDropout {
        #[doc = doc_of!("faults.fbg_dropout.fraction")]
        fraction: f64 = 0.3,
    }
);
fault!(
    #[doc = doc_of!("faults.fbg_noise")]
    FbgNoise {
        #[doc = doc_of!("faults.fbg_noise.noise_pm")]
        noise_pm: f64 = 60.0,
    }
);
fault!(
    #[doc = doc_of!("faults.fbg_drift")]
    FbgDrift {
        #[doc = doc_of!("faults.fbg_drift.pm_per_s")]
        pm_per_s: f64 = 40.0,
    }
);
fault!(
    #[doc = doc_of!("faults.fbg_non_finite")]
    FbgNonFinite {
        #[doc = doc_of!("faults.fbg_non_finite.probability")]
        probability: f64 = 0.3,
    }
);
fault!(
    #[doc = doc_of!("faults.motor_stall")]
    MotorStall {
        #[doc = doc_of!("faults.motor_stall.axis")]
        axis: u8 = 3,
    }
);
fault!(
    #[doc = doc_of!("faults.wheel_slip")]
    WheelSlip {
        #[doc = doc_of!("faults.wheel_slip.grip")]
        grip: f64 = 0.0,
    }
);
fault!(
    #[doc = doc_of!("faults.encoder_glitch")]
    EncoderGlitch {
        #[doc = doc_of!("faults.encoder_glitch.axis")]
        axis: u8 = 3,
        #[doc = doc_of!("faults.encoder_glitch.probability")]
        probability: f64 = 0.3,
        #[doc = doc_of!("faults.encoder_glitch.jump")]
        jump: f64 = 0.05,
        #[doc = doc_of!("faults.encoder_glitch.non_finite")]
        non_finite: bool = false,
    }
);
fault!(
    #[doc = doc_of!("faults.command_latency")]
    CommandLatency {
        #[doc = doc_of!("faults.command_latency.latency_s")]
        latency_s: f64 = 0.2,
    }
);

#[doc = doc_of!("faults")]
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FaultsConfig {
    #[doc = doc_of!("faults.camera_drop")]
    pub camera_drop: CameraDrop,
    #[doc = doc_of!("faults.camera_freeze")]
    pub camera_freeze: CameraFreeze,
    #[doc = doc_of!("faults.camera_blackout")]
    pub camera_blackout: CameraBlackout,
    #[doc = doc_of!("faults.camera_saturation")]
    pub camera_saturation: CameraSaturation,
    #[doc = doc_of!("faults.fbg_dropout")]
    pub fbg_dropout: FbgDropout,
    #[doc = doc_of!("faults.fbg_noise")]
    pub fbg_noise: FbgNoise,
    #[doc = doc_of!("faults.fbg_drift")]
    pub fbg_drift: FbgDrift,
    #[doc = doc_of!("faults.fbg_non_finite")]
    pub fbg_non_finite: FbgNonFinite,
    #[doc = doc_of!("faults.motor_stall")]
    pub motor_stall: MotorStall,
    #[doc = doc_of!("faults.wheel_slip")]
    pub wheel_slip: WheelSlip,
    #[doc = doc_of!("faults.encoder_glitch")]
    pub encoder_glitch: EncoderGlitch,
    #[doc = doc_of!("faults.command_latency")]
    pub command_latency: CommandLatency,
}

/// A fault class: one `[faults]` sub-table. Its serialised name is [`FaultKind::as_str`]
/// (also its `Display`), the sub-table's name and the stream `faults.<name>` of its draws.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum FaultKind {
    /// `camera_drop`: frames lost.
    CameraDrop,
    /// `camera_freeze`: the last frame repeated.
    CameraFreeze,
    /// `camera_blackout`: black frames.
    CameraBlackout,
    /// `camera_saturation`: a saturated disc at the image centre.
    CameraSaturation,
    /// `fbg_dropout`: gratings lost.
    FbgDropout,
    /// `fbg_noise`: wavelength noise.
    FbgNoise,
    /// `fbg_drift`: a wavelength drift.
    FbgDrift,
    /// `fbg_non_finite`: non-finite wavelengths.
    FbgNonFinite,
    /// `motor_stall`: one axis stalled.
    MotorStall,
    /// `wheel_slip`: the insertion wheels slip.
    WheelSlip,
    /// `encoder_glitch`: encoder jumps (or non-finite readings).
    EncoderGlitch,
    /// `command_latency`: commands delayed.
    CommandLatency,
}

impl FaultKind {
    /// Every class, in table order (the `[faults]` sub-tables).
    pub const ALL: [FaultKind; 12] = [
        FaultKind::CameraDrop,
        FaultKind::CameraFreeze,
        FaultKind::CameraBlackout,
        FaultKind::CameraSaturation,
        FaultKind::FbgDropout,
        FaultKind::FbgNoise,
        FaultKind::FbgDrift,
        FaultKind::FbgNonFinite,
        FaultKind::MotorStall,
        FaultKind::WheelSlip,
        FaultKind::EncoderGlitch,
        FaultKind::CommandLatency,
    ];

    /// The name in every output (the `[faults]` sub-table).
    pub const fn as_str(self) -> &'static str {
        match self {
            FaultKind::CameraDrop => "camera_drop",
            FaultKind::CameraFreeze => "camera_freeze",
            FaultKind::CameraBlackout => "camera_blackout",
            FaultKind::CameraSaturation => "camera_saturation",
            FaultKind::FbgDropout => "fbg_dropout",
            FaultKind::FbgNoise => "fbg_noise",
            FaultKind::FbgDrift => "fbg_drift",
            FaultKind::FbgNonFinite => "fbg_non_finite",
            FaultKind::MotorStall => "motor_stall",
            FaultKind::WheelSlip => "wheel_slip",
            FaultKind::EncoderGlitch => "encoder_glitch",
            FaultKind::CommandLatency => "command_latency",
        }
    }

    /// The class named `name` ([`FaultKind::as_str`]).
    pub fn from_name(name: &str) -> Option<FaultKind> {
        FaultKind::ALL.into_iter().find(|k| k.as_str() == name)
    }

    /// Whether it acts on the FBG samples.
    pub fn is_fbg(self) -> bool {
        matches!(
            self,
            FaultKind::FbgDropout
                | FaultKind::FbgNoise
                | FaultKind::FbgDrift
                | FaultKind::FbgNonFinite
        )
    }
}

impl std::fmt::Display for FaultKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.pad(self.as_str())
    }
}

impl Serialize for FaultKind {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.as_str())
    }
}

/// The fault names, in table order (the `[faults]` sub-tables): [`FaultKind::ALL`]'s names.
pub const FAULT_NAMES: [&str; 12] = {
    let mut names = [""; 12];
    let mut i = 0;
    while i < names.len() {
        names[i] = FaultKind::ALL[i].as_str();
        i += 1;
    }
    names
};

impl FaultsConfig {
    /// The schedule of the fault class `kind`.
    pub fn schedule(&self, kind: FaultKind) -> Schedule {
        match kind {
            FaultKind::CameraDrop => self.camera_drop.schedule(),
            FaultKind::CameraFreeze => self.camera_freeze.schedule(),
            FaultKind::CameraBlackout => self.camera_blackout.schedule(),
            FaultKind::CameraSaturation => self.camera_saturation.schedule(),
            FaultKind::FbgDropout => self.fbg_dropout.schedule(),
            FaultKind::FbgNoise => self.fbg_noise.schedule(),
            FaultKind::FbgDrift => self.fbg_drift.schedule(),
            FaultKind::FbgNonFinite => self.fbg_non_finite.schedule(),
            FaultKind::MotorStall => self.motor_stall.schedule(),
            FaultKind::WheelSlip => self.wheel_slip.schedule(),
            FaultKind::EncoderGlitch => self.encoder_glitch.schedule(),
            FaultKind::CommandLatency => self.command_latency.schedule(),
        }
    }

    /// Whether any fault is on.
    pub fn any(&self) -> bool {
        FaultKind::ALL.iter().any(|&k| self.schedule(k).enabled())
    }

    /// Range checks; returns the failing field and the reason.
    pub fn validate(&self) -> Result<(), (String, String)> {
        for n in FaultKind::ALL {
            let s = self.schedule(n);
            for (f, v) in [
                ("start_s", s.start_s),
                ("duration_s", s.duration_s),
                ("rate_per_s", s.rate_per_s),
            ] {
                if !(v.is_finite() && v >= 0.0) {
                    return Err((
                        format!("faults.{n}.{f}"),
                        format!("must be finite and non-negative, got {v}"),
                    ));
                }
            }
        }
        let unit = [
            (
                "faults.camera_drop.probability",
                self.camera_drop.probability,
            ),
            (
                "faults.camera_saturation.fraction",
                self.camera_saturation.fraction,
            ),
            ("faults.fbg_dropout.fraction", self.fbg_dropout.fraction),
            (
                "faults.fbg_non_finite.probability",
                self.fbg_non_finite.probability,
            ),
            ("faults.wheel_slip.grip", self.wheel_slip.grip),
            (
                "faults.encoder_glitch.probability",
                self.encoder_glitch.probability,
            ),
        ];
        for (f, v) in unit {
            if !(0.0..=1.0).contains(&v) {
                return Err((f.into(), format!("must be in [0, 1], got {v}")));
            }
        }
        for (f, v) in [
            ("faults.fbg_noise.noise_pm", self.fbg_noise.noise_pm),
            ("faults.fbg_drift.pm_per_s", self.fbg_drift.pm_per_s.abs()),
            ("faults.encoder_glitch.jump", self.encoder_glitch.jump.abs()),
            (
                "faults.command_latency.latency_s",
                self.command_latency.latency_s,
            ),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err((
                    f.into(),
                    format!("must be finite and non-negative, got {v}"),
                ));
            }
        }
        for (f, a) in [
            ("faults.motor_stall.axis", self.motor_stall.axis),
            ("faults.encoder_glitch.axis", self.encoder_glitch.axis),
        ] {
            if !(1..=3).contains(&a) {
                return Err((f.into(), format!("must be 1, 2 or 3, got {a}")));
            }
        }
        Ok(())
    }
}

/// Physical fault hooks a plant may offer (the twin does). The defaults do nothing and
/// return `false`: the wrapper then emulates what it can.
pub trait FaultHooks {
    /// Scales the insertion wheels' grip (1 = as configured). Returns whether it is supported.
    fn set_wheel_grip(&mut self, _grip: f64) -> bool {
        false
    }
    /// Blocks (or frees) the motor of `axis` (0..3). Returns whether it is supported.
    fn set_motor_stalled(&mut self, _axis: usize, _stalled: bool) -> bool {
        false
    }
}

impl FaultHooks for Twin {
    fn set_wheel_grip(&mut self, grip: f64) -> bool {
        Twin::set_wheel_grip(self, grip);
        true
    }
    fn set_motor_stalled(&mut self, axis: usize, stalled: bool) -> bool {
        Twin::set_motor_stalled(self, axis, stalled);
        true
    }
}

#[derive(Debug, Clone)]
struct Active {
    kind: FaultKind,
    episodes: Vec<(u64, u64)>,
    rng: SimRng,
}

impl Active {
    fn on(&self, t: u64) -> bool {
        // Episodes are sorted by onset.
        let i = self.episodes.partition_point(|e| e.0 <= t);
        i > 0 && t < self.episodes[i - 1].1
    }

    /// Time spent inside episodes up to `t`, in seconds.
    fn time_on_s(&self, t: u64) -> f64 {
        self.episodes
            .iter()
            .take_while(|e| e.0 <= t)
            .map(|e| (t.min(e.1) - e.0) as f64 * 1e-9)
            .sum()
    }
}

/// A [`Plant`] with faults injected between it and the controller (see the module
/// documentation). It dereferences to the wrapped plant, so ground truth stays readable.
pub struct FaultyPlant<P> {
    inner: P,
    cfg: FaultsConfig,
    faults: Vec<Active>,
    now_ns: u64,
    last_frame: Option<CameraFrame>,
    queue: VecDeque<(u64, MotorCommand)>,
    grip_applied: Option<bool>,
    stall_applied: Option<bool>,
    stall_emulated: bool,
    panic_at_ns: Option<u64>,
}

impl<P> Deref for FaultyPlant<P> {
    type Target = P;
    fn deref(&self) -> &P {
        &self.inner
    }
}

impl<P> DerefMut for FaultyPlant<P> {
    fn deref_mut(&mut self) -> &mut P {
        &mut self.inner
    }
}

impl<P: Plant + FaultHooks> FaultyPlant<P> {
    /// Wraps `inner`; episodes are drawn up to `horizon_ns` from the streams
    /// `faults.<name>` of `seed`. With every fault off the wrapper is transparent.
    pub fn new(inner: P, cfg: &FaultsConfig, seed: u64, horizon_ns: u64) -> Self {
        let root = SimRng::new(seed);
        let faults = FaultKind::ALL
            .iter()
            .filter_map(|&kind| {
                let s = cfg.schedule(kind);
                let mut rng = root.fork(&format!("faults.{kind}"));
                let episodes = s.episodes(&mut rng, horizon_ns);
                (!episodes.is_empty()).then_some(Active {
                    kind,
                    episodes,
                    rng,
                })
            })
            .collect();
        Self {
            inner,
            cfg: cfg.clone(),
            faults,
            now_ns: 0,
            last_frame: None,
            queue: VecDeque::new(),
            grip_applied: None,
            stall_applied: None,
            stall_emulated: false,
            panic_at_ns: None,
        }
    }

    /// The wrapped plant.
    pub fn inner(&self) -> &P {
        &self.inner
    }

    /// Unwraps.
    pub fn into_inner(self) -> P {
        self.inner
    }

    /// The first onset of the fault `kind`, in nanoseconds, if it has one.
    pub fn first_onset_ns(&self, kind: FaultKind) -> Option<u64> {
        self.faults
            .iter()
            .find(|f| f.kind == kind)
            .and_then(|f| f.episodes.first().map(|e| e.0))
    }

    /// The faults on at `t_ns`.
    pub fn active_at(&self, t_ns: u64) -> Vec<FaultKind> {
        self.faults
            .iter()
            .filter(|f| f.on(t_ns))
            .map(|f| f.kind)
            .collect()
    }

    /// Crash testing: the plant panics when advanced to `t_ns` or later (a stand-in for a bug
    /// anywhere in the loop; tests use it to check that a crashed run leaves its outputs).
    pub fn panic_at(&mut self, t_ns: u64) {
        self.panic_at_ns = Some(t_ns);
    }

    fn fault(&mut self, kind: FaultKind) -> Option<&mut Active> {
        let t = self.now_ns;
        self.faults.iter_mut().find(|f| f.kind == kind && f.on(t))
    }

    fn is_on(&self, kind: FaultKind) -> bool {
        self.faults
            .iter()
            .any(|f| f.kind == kind && f.on(self.now_ns))
    }
}

impl<P: Plant + FaultHooks> Plant for FaultyPlant<P> {
    fn advance_to(&mut self, t: Stamp) -> Result<(), PlantError> {
        if self.panic_at_ns.is_some_and(|p| t.t_ns >= p) {
            panic!(
                "injected crash at t = {} ns (FaultyPlant::panic_at)",
                t.t_ns
            );
        }
        // Delayed commands reach the motors at their due time, between control steps (to the
        // twin's physics step), not at the next command: a latency shorter than a frame
        // period is then the latency it names, not one period.
        while let Some(&(due, _)) = self.queue.front() {
            if due > t.t_ns {
                break;
            }
            if due > self.now_ns {
                self.now_ns = due;
                self.apply_mechanical_faults();
                self.inner.advance_to(Stamp::new(due, t.seq))?;
            }
            if let Some((_, cmd)) = self.queue.pop_front() {
                Motors::command(&mut self.inner, &cmd)
                    .map_err(|e| PlantError(format!("{}: delayed command: {e}", e.device())))?;
            }
        }
        self.now_ns = t.t_ns;
        self.apply_mechanical_faults();
        self.inner.advance_to(t)
    }

    /// The wrapped plant's: its stamp is the rendered frame's, so a dropped frame leaves it
    /// unused and a frozen one (restamped) still gets the truth of the frame rendered now.
    fn given_depth(&self) -> Option<endotwin_controller::GivenDepth<'_>> {
        self.inner.given_depth()
    }
}

impl<P: Plant + FaultHooks> FaultyPlant<P> {
    /// Wheel slip and motor stall as they stand at `now_ns`, applied to the plant on a change.
    fn apply_mechanical_faults(&mut self) {
        let slip = self.is_on(FaultKind::WheelSlip);
        if self.grip_applied != Some(slip) && (slip || self.grip_applied.is_some()) {
            self.inner
                .set_wheel_grip(if slip { self.cfg.wheel_slip.grip } else { 1.0 });
            self.grip_applied = Some(slip);
        }
        let stall = self.is_on(FaultKind::MotorStall);
        if self.stall_applied != Some(stall) && (stall || self.stall_applied.is_some()) {
            let axis = (self.cfg.motor_stall.axis.clamp(1, 3) - 1) as usize;
            self.stall_emulated = !self.inner.set_motor_stalled(axis, stall) && stall;
            self.stall_applied = Some(stall);
        }
    }
}

impl<P: Plant + FaultHooks> Camera for FaultyPlant<P> {
    type Error = <P as Camera>::Error;
    fn grab(&mut self, now: Stamp) -> Result<Option<CameraFrame>, Self::Error> {
        let Some(mut f) = Camera::grab(&mut self.inner, now)? else {
            return Ok(None);
        };
        let p_drop = self.cfg.camera_drop.probability;
        if let Some(a) = self.fault(FaultKind::CameraDrop) {
            if a.rng.uniform() < p_drop {
                return Ok(None);
            }
        }
        if self.is_on(FaultKind::CameraFreeze) {
            if let Some(last) = &self.last_frame {
                let mut frozen = last.clone();
                frozen.stamp = f.stamp;
                return Ok(Some(frozen));
            }
        }
        if self.is_on(FaultKind::CameraBlackout) {
            f.rgb.fill(1);
        } else if self.is_on(FaultKind::CameraSaturation) {
            let (w, h) = (f.width as f64, f.height as f64);
            let r2 = self.cfg.camera_saturation.fraction * w * h / std::f64::consts::PI;
            for y in 0..f.height as usize {
                for x in 0..f.width as usize {
                    let (dx, dy) = (x as f64 + 0.5 - 0.5 * w, y as f64 + 0.5 - 0.5 * h);
                    if dx * dx + dy * dy <= r2 {
                        let i = 3 * (y * f.width as usize + x);
                        if let Some(px) = f.rgb.get_mut(i..i + 3) {
                            px.fill(255);
                        }
                    }
                }
            }
        }
        self.last_frame = Some(f.clone());
        Ok(Some(f))
    }
}

impl<P: Plant + FaultHooks> FbgInterrogator for FaultyPlant<P> {
    type Error = <P as FbgInterrogator>::Error;
    fn read(&mut self, now: Stamp) -> Result<Option<FbgSample>, Self::Error> {
        let Some(mut s) = FbgInterrogator::read(&mut self.inner, now)? else {
            return Ok(None);
        };
        let t = s.stamp.t_ns;
        let n = s.wavelength_nm.len();
        let cfg = self.cfg.clone();
        for a in self.faults.iter_mut().filter(|a| a.kind.is_fbg()) {
            if a.kind == FaultKind::FbgDrift {
                // Accumulated over every episode so far (it does not cool back by itself).
                let shift_nm = cfg.fbg_drift.pm_per_s * a.time_on_s(t) * 1e-3;
                if shift_nm != 0.0 {
                    s.wavelength_nm.iter_mut().for_each(|w| *w += shift_nm);
                }
                continue;
            }
            if !a.on(t) {
                continue;
            }
            match a.kind {
                FaultKind::FbgDropout => {
                    let nc = s.n_cores.max(1);
                    for j in 0..s.n_gratings {
                        if a.rng.uniform() < cfg.fbg_dropout.fraction {
                            for c in 0..nc {
                                if let (Some(w), Some(v)) = (
                                    s.wavelength_nm.get_mut(j * nc + c),
                                    s.valid.get_mut(j * nc + c),
                                ) {
                                    *w = f64::NAN;
                                    *v = false;
                                }
                            }
                        }
                    }
                }
                FaultKind::FbgNoise => s
                    .wavelength_nm
                    .iter_mut()
                    .for_each(|w| *w += cfg.fbg_noise.noise_pm * 1e-3 * a.rng.normal()),
                FaultKind::FbgNonFinite
                    if a.rng.uniform() < cfg.fbg_non_finite.probability && n > 0 =>
                {
                    for k in 0..(n / 10).max(1) {
                        let i = (a.rng.next_u64() % n as u64) as usize;
                        s.wavelength_nm[i] = [f64::NAN, f64::INFINITY, f64::NEG_INFINITY][k % 3];
                    }
                }
                _ => {}
            }
        }
        Ok(Some(s))
    }
}

impl<P: Plant + FaultHooks> Motors for FaultyPlant<P> {
    type Error = <P as Motors>::Error;
    fn state(&mut self) -> Result<MotorState, Self::Error> {
        let mut m = Motors::state(&mut self.inner)?;
        let g = self.cfg.encoder_glitch.clone();
        if let Some(a) = self.fault(FaultKind::EncoderGlitch) {
            if a.rng.uniform() < g.probability {
                let i = (g.axis.clamp(1, 3) - 1) as usize;
                if g.non_finite {
                    m.position[i] = if a.rng.uniform() < 0.5 {
                        f64::NAN
                    } else {
                        f64::INFINITY
                    };
                    m.velocity[i] = f64::NAN;
                } else {
                    m.position[i] += if a.rng.uniform() < 0.5 {
                        -g.jump
                    } else {
                        g.jump
                    };
                }
            }
        }
        Ok(m)
    }

    fn command(&mut self, cmd: &MotorCommand) -> Result<(), Self::Error> {
        let mut cmd = cmd.clone();
        if self.stall_emulated {
            cmd.velocity[(self.cfg.motor_stall.axis.clamp(1, 3) - 1) as usize] = 0.0;
        }
        if self.is_on(FaultKind::CommandLatency) || !self.queue.is_empty() {
            let delay = if self.is_on(FaultKind::CommandLatency) {
                Stamp::ns_from_seconds(self.cfg.command_latency.latency_s)
            } else {
                0
            };
            // Queued in order of issue; those due now go at once, the rest as the plant
            // advances (`advance_to`).
            self.queue
                .push_back((self.now_ns.saturating_add(delay), cmd));
            let mut due = None;
            while self.queue.front().is_some_and(|(t, _)| *t <= self.now_ns) {
                due = self.queue.pop_front().map(|(_, c)| c);
            }
            return match due {
                Some(c) => Motors::command(&mut self.inner, &c),
                None => Ok(()),
            };
        }
        Motors::command(&mut self.inner, &cmd)
    }

    fn halt(&mut self) -> Result<(), Self::Error> {
        // A halt is immediate: it does not queue behind delayed commands.
        self.queue.clear();
        Motors::halt(&mut self.inner)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::field_docs::field_doc;

    impl FaultHooks for crate::runner::tests::MockPlant {}

    /// A latency shorter than the control period delays the command by that latency (to the
    /// plant's time resolution), not until the next command.
    #[test]
    fn a_command_latency_takes_effect_at_its_due_time() {
        let cfg = FaultsConfig {
            command_latency: CommandLatency {
                start_s: 0.0,
                duration_s: 100.0,
                rate_per_s: 0.0,
                latency_s: 0.010,
            },
            ..Default::default()
        };
        let mut p = FaultyPlant::new(
            crate::runner::tests::MockPlant::at_rest(),
            &cfg,
            1,
            1_000_000_000,
        );
        let period = 33_333_333u64;
        let mut cmd = MotorCommand::stop(Stamp::new(0, 0));
        cmd.velocity = [1.0, 0.0, 0.0];
        Motors::command(&mut p, &cmd).unwrap();
        assert_eq!(p.inner().q[0], 0.0, "not applied at once");
        p.advance_to(Stamp::new(period, 1)).unwrap();
        // Moving from 10 ms to the period's end.
        let moved = (period - 10_000_000) as f64 * 1e-9;
        assert!(
            (p.inner().q[0] - moved).abs() < 1e-12,
            "q1 {} vs {moved}",
            p.inner().q[0]
        );
        // A halt is immediate and drops what is queued.
        Motors::command(&mut p, &MotorCommand::stop(Stamp::new(period, 1))).unwrap();
        Motors::halt(&mut p).unwrap();
        let q = p.inner().q[0];
        p.advance_to(Stamp::new(2 * period, 2)).unwrap();
        assert_eq!(p.inner().q[0], q);
    }

    #[test]
    fn schedules_are_seeded_and_bounded() {
        let s = Schedule {
            start_s: 1.0,
            duration_s: 0.5,
            rate_per_s: 0.5,
        };
        let a = s.episodes(&mut SimRng::new(3).fork("faults.x"), 60_000_000_000);
        let b = s.episodes(&mut SimRng::new(3).fork("faults.x"), 60_000_000_000);
        assert_eq!(a, b);
        assert!(
            a.len() > 10 && a.len() < 50,
            "{} episodes in 60 s at 0.5/s",
            a.len()
        );
        assert!(
            a.windows(2).all(|w| w[1].0 >= w[0].1),
            "episodes do not overlap"
        );
        assert!(a[0].0 > 1_000_000_000);
        let one = Schedule {
            start_s: 2.0,
            duration_s: 1.0,
            rate_per_s: 0.0,
        }
        .episodes(&mut SimRng::new(1), 10);
        assert_eq!(one, vec![(2_000_000_000, 3_000_000_000)]);
        assert!(Schedule {
            start_s: 2.0,
            duration_s: 0.0,
            rate_per_s: 1.0
        }
        .episodes(&mut SimRng::new(1), 10)
        .is_empty());
    }

    #[test]
    fn every_field_is_documented_and_validated() {
        let text = toml::to_string(&FaultsConfig::default()).unwrap();
        let mut table = String::new();
        for line in text.lines() {
            let t = line.trim();
            if let Some(h) = t.strip_prefix('[').and_then(|l| l.strip_suffix(']')) {
                table = format!("faults.{h}");
                assert!(field_doc(&table).is_some(), "{table}");
            } else if let Some((k, _)) = t.split_once('=') {
                let p = format!("{table}.{}", k.trim());
                assert!(field_doc(&p).is_some(), "{p}");
            }
        }
        assert!(FaultsConfig::default().validate().is_ok());
        let mut c = FaultsConfig::default();
        c.motor_stall.axis = 4;
        assert_eq!(c.validate().unwrap_err().0, "faults.motor_stall.axis");
        c = FaultsConfig::default();
        c.camera_drop.duration_s = f64::NAN;
        assert_eq!(c.validate().unwrap_err().0, "faults.camera_drop.duration_s");
    }
}

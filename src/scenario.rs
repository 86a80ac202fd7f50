//! Typed scenarios: one TOML file describes a whole experiment (phantom, endoscope, sensors,
//! motors, controller, goal, seed), after Drake's `hardware_sim` scenarios.
//!
//! Every section has documented defaults, unknown fields are rejected, and
//! [`Scenario::load`] reports one error naming the file, the line and the field.
//! [`Scenario::defaults_toml`] writes every default back out, commented.

use std::cmp::Ordering;
use std::fmt;
use std::path::{Path, PathBuf};

use endotwin_controller::fbg::FbgFilterParams;
use endotwin_controller::NavigatorParams;
use endotwin_hal::MotorLimits;
use endotwin_sim::config::{
    CameraConfig, EndoscopeConfig, FibreConfig, LightConfig, PhantomConfig, PhysicsConfig,
    TendonConfig, TissueConfig, WheelConfig,
};
use endotwin_sim::twin::TwinConfig;
use serde::{Deserialize, Serialize};

pub use crate::safety::SafetyConfig;

/// Where the controller's depth comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DepthSource {
    /// The VDEN network through ONNX Runtime (what the robot uses).
    Vden,
    /// The renderer's true depth (sim-only, for fast tests). Named `oracle` in every output.
    Oracle,
    /// Depth from the tip light's inverse-square shading (classical; valid on the robot):
    /// `endotwin_controller::shading_depth`.
    Shading,
}

#[doc = doc_of!("depth")]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DepthConfig {
    #[doc = doc_of!("depth.source")]
    pub source: DepthSource,
    #[doc = doc_of!("depth.model")]
    /// Relative paths are resolved against the repository root.
    pub model: PathBuf,
    #[doc = doc_of!("depth.threads")]
    pub threads: u32,
    #[doc = doc_of!("depth.shading")]
    pub shading: endotwin_controller::shading_depth::ShadingParams,
}

impl Default for DepthConfig {
    fn default() -> Self {
        Self {
            source: DepthSource::Oracle,
            model: PathBuf::from("assets/vden-small-int8.onnx"),
            threads: 1,
            shading: Default::default(),
        }
    }
}

#[doc = doc_of!("goal")]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GoalConfig {
    #[doc = doc_of!("goal.progress_m")]
    /// The phantom's own goal is its far end, or the caecum in Task 3.
    pub progress_m: Option<f64>,
    #[doc = doc_of!("goal.time_limit_s")]
    pub time_limit_s: f64,
    #[doc = doc_of!("goal.insertion_m")]
    pub insertion_m: Option<f64>,
}

impl Default for GoalConfig {
    fn default() -> Self {
        Self {
            progress_m: None,
            time_limit_s: 600.0,
            insertion_m: None,
        }
    }
}

/// Default motor limits: deflection pulleys +-2.5 rad at 1.5 rad/s; insertion 0..1.5 m at 30 mm/s.
pub fn default_motor_limits() -> MotorLimits {
    MotorLimits {
        position_min: [-2.5, -2.5, 0.0],
        position_max: [2.5, 2.5, 1.5],
        velocity_max: [1.5, 1.5, 0.03],
    }
}

/// Hands the camera's field-of-view mask to the ROI (`controller.roi.fov_mask_radius_frac`):
/// the camera declares it, the ROI applies it. A value set in the controller section too must
/// agree. Errors are (field, message).
pub fn fov_mask_into_roi(
    camera: Option<f64>,
    roi: &mut endotwin_controller::RoiParams,
) -> Result<(), (String, String)> {
    if let Some(frac) = camera {
        endotwin_controller::roi::validate_fov_mask(frac)
            .map_err(|m| ("camera.fov_mask_radius_frac".to_string(), m))?;
        match roi.fov_mask_radius_frac {
            Some(r) if r != frac => {
                return Err((
                    "controller.roi.fov_mask_radius_frac".into(),
                    format!("{r} disagrees with camera.fov_mask_radius_frac = {frac} (the camera declares its field of view; leave the controller's unset)"),
                ))
            }
            _ => roi.fov_mask_radius_frac = Some(frac),
        }
    }
    Ok(())
}

/// A whole scenario.
///
/// The twin's sections ([`TwinConfig`]: phantom, endoscope, tendons, wheels, physics, tissue,
/// camera, lights, fbg, motors) are held once, in [`Scenario::twin`], and are read from and
/// written to top-level tables of the same names as the other sections: a scenario file is
/// flat, `twin` is not a table of its own. Serde's `flatten` would lose `deny_unknown_fields`
/// and the field paths of errors, so the (de)serialisation is written out below; it behaves as
/// `#[derive]` with `#[serde(default, deny_unknown_fields)]` would on the flat struct.
#[derive(Debug, Clone, PartialEq)]
pub struct Scenario {
    #[doc = doc_of!("name")]
    pub name: String,
    #[doc = doc_of!("seed")]
    pub seed: u64,
    #[doc = doc_of!("goal")]
    pub goal: GoalConfig,
    #[doc = doc_of!("safety")]
    pub safety: SafetyConfig,
    /// The twin: phantom, endoscope body, drives, physics, tissue, camera, lights, FBG fibre
    /// and motor limits (the tables `[phantom]` ... `[motors]`).
    pub twin: TwinConfig,
    #[doc = doc_of!("controller")]
    pub controller: NavigatorParams,
    #[doc = doc_of!("shape_sensing")]
    pub shape_sensing: FbgFilterParams,
    #[doc = doc_of!("depth")]
    pub depth: DepthConfig,
    #[doc = doc_of!("faults")]
    pub faults: crate::faults::FaultsConfig,
    /// The physical robot's devices (`[hardware]`, see [`crate::hardware`]): present in a
    /// robot configuration, ignored by the twin.
    pub hardware: Option<crate::hardware::HardwareConfig>,
}

/// The default twin of a scenario (Task 1's builtin phantom, the default scope and sensors).
pub fn default_twin() -> TwinConfig {
    TwinConfig {
        phantom: PhantomConfig::default(),
        endoscope: EndoscopeConfig::default(),
        tendons: TendonConfig::default(),
        wheels: WheelConfig::default(),
        physics: PhysicsConfig::default(),
        tissue: TissueConfig::default(),
        camera: CameraConfig::default(),
        lights: LightConfig::default(),
        fbg: FibreConfig::default(),
        motors: default_motor_limits(),
    }
}

impl Default for Scenario {
    fn default() -> Self {
        Self {
            name: "task1".into(),
            seed: 1,
            goal: GoalConfig::default(),
            safety: SafetyConfig::default(),
            twin: default_twin(),
            controller: NavigatorParams::default(),
            shape_sensing: FbgFilterParams::default(),
            depth: DepthConfig::default(),
            faults: crate::faults::FaultsConfig::default(),
            hardware: None,
        }
    }
}

/// The top-level tables of a scenario file, in file order.
const SCENARIO_FIELDS: &[&str] = &[
    "name",
    "seed",
    "goal",
    "safety",
    "phantom",
    "endoscope",
    "tendons",
    "wheels",
    "physics",
    "tissue",
    "camera",
    "lights",
    "fbg",
    "motors",
    "controller",
    "shape_sensing",
    "depth",
    "faults",
    "hardware",
];

/// A top-level key of a scenario file. Deserialised as a field identifier, so an unknown key
/// is reported as serde's derive reports it (`unknown field `x`, expected one of ...`), at the
/// key's span, and the key becomes the first element of the error's field path.
#[derive(Deserialize, Clone, Copy)]
#[serde(field_identifier, rename_all = "snake_case")]
enum ScenarioField {
    Name,
    Seed,
    Goal,
    Safety,
    Phantom,
    Endoscope,
    Tendons,
    Wheels,
    Physics,
    Tissue,
    Camera,
    Lights,
    Fbg,
    Motors,
    Controller,
    ShapeSensing,
    Depth,
    Faults,
    Hardware,
}

impl Serialize for Scenario {
    fn serialize<S: serde::Serializer>(&self, ser: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeStruct;
        let t = &self.twin;
        let mut st = ser.serialize_struct("Scenario", SCENARIO_FIELDS.len())?;
        st.serialize_field("name", &self.name)?;
        st.serialize_field("seed", &self.seed)?;
        st.serialize_field("goal", &self.goal)?;
        st.serialize_field("safety", &self.safety)?;
        st.serialize_field("phantom", &t.phantom)?;
        st.serialize_field("endoscope", &t.endoscope)?;
        st.serialize_field("tendons", &t.tendons)?;
        st.serialize_field("wheels", &t.wheels)?;
        st.serialize_field("physics", &t.physics)?;
        st.serialize_field("tissue", &t.tissue)?;
        st.serialize_field("camera", &t.camera)?;
        st.serialize_field("lights", &t.lights)?;
        st.serialize_field("fbg", &t.fbg)?;
        st.serialize_field("motors", &t.motors)?;
        st.serialize_field("controller", &self.controller)?;
        st.serialize_field("shape_sensing", &self.shape_sensing)?;
        st.serialize_field("depth", &self.depth)?;
        st.serialize_field("faults", &self.faults)?;
        if let Some(h) = &self.hardware {
            st.serialize_field("hardware", h)?;
        } else {
            st.skip_field("hardware")?;
        }
        st.end()
    }
}

impl<'de> Deserialize<'de> for Scenario {
    fn deserialize<D: serde::Deserializer<'de>>(de: D) -> Result<Self, D::Error> {
        struct Visit;
        impl<'de> serde::de::Visitor<'de> for Visit {
            type Value = Scenario;
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str("struct Scenario")
            }
            fn visit_map<A: serde::de::MapAccess<'de>>(
                self,
                mut map: A,
            ) -> Result<Scenario, A::Error> {
                use ScenarioField as F;
                let mut s = Scenario::default();
                let mut seen = [false; SCENARIO_FIELDS.len()];
                while let Some(key) = map.next_key::<ScenarioField>()? {
                    if std::mem::replace(&mut seen[key as usize], true) {
                        return Err(serde::de::Error::duplicate_field(
                            SCENARIO_FIELDS[key as usize],
                        ));
                    }
                    let t = &mut s.twin;
                    match key {
                        F::Name => s.name = map.next_value()?,
                        F::Seed => s.seed = map.next_value()?,
                        F::Goal => s.goal = map.next_value()?,
                        F::Safety => s.safety = map.next_value()?,
                        F::Phantom => t.phantom = map.next_value()?,
                        F::Endoscope => t.endoscope = map.next_value()?,
                        F::Tendons => t.tendons = map.next_value()?,
                        F::Wheels => t.wheels = map.next_value()?,
                        F::Physics => t.physics = map.next_value()?,
                        F::Tissue => t.tissue = map.next_value()?,
                        F::Camera => t.camera = map.next_value()?,
                        F::Lights => t.lights = map.next_value()?,
                        F::Fbg => t.fbg = map.next_value()?,
                        F::Motors => t.motors = map.next_value()?,
                        F::Controller => s.controller = map.next_value()?,
                        F::ShapeSensing => s.shape_sensing = map.next_value()?,
                        F::Depth => s.depth = map.next_value()?,
                        F::Faults => s.faults = map.next_value()?,
                        F::Hardware => s.hardware = Some(map.next_value()?),
                    }
                }
                Ok(s)
            }
        }
        de.deserialize_struct("Scenario", SCENARIO_FIELDS, Visit)
    }
}

/// One clear scenario error: the file, the line (when known), the field, and what is wrong.
#[derive(Debug, Clone, PartialEq)]
pub struct ScenarioError {
    /// The scenario file.
    pub file: PathBuf,
    /// 1-based line, when known.
    pub line: Option<usize>,
    /// Dotted field path (`camera.fps`), when known.
    pub field: Option<String>,
    /// What is wrong.
    pub message: String,
}

impl fmt::Display for ScenarioError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.file.display())?;
        if let Some(l) = self.line {
            write!(f, ":{l}")?;
        }
        if let Some(field) = &self.field {
            write!(f, ": field `{field}`")?;
        }
        write!(f, ": {}", self.message)
    }
}

impl std::error::Error for ScenarioError {}

/// 1-based line of a byte offset.
pub(crate) fn line_of(text: &str, offset: usize) -> usize {
    text[..offset.min(text.len())]
        .bytes()
        .filter(|&b| b == b'\n')
        .count()
        + 1
}

/// Best-effort line of a dotted field path: the line of `key =` inside the `[table]` header
/// that holds it (or of the table header itself).
pub(crate) fn line_of_field(text: &str, field: &str) -> Option<usize> {
    let (table, key) = match field.rsplit_once('.') {
        Some((t, k)) => (t, k),
        None => ("", field),
    };
    let mut current = String::new();
    let mut table_line = None;
    for (i, raw) in text.lines().enumerate() {
        let line = raw.trim();
        if let Some(h) = line.strip_prefix('[').and_then(|l| l.strip_suffix(']')) {
            current = h.trim_matches(|c| c == '[' || c == ']').trim().to_string();
            if current == table {
                table_line = Some(i + 1);
            }
            continue;
        }
        if current == table {
            if let Some((k, _)) = line.split_once('=') {
                if k.trim() == key {
                    return Some(i + 1);
                }
            }
        }
    }
    table_line
}

impl Scenario {
    /// Parses a scenario from TOML text. `file` is used in messages and to resolve relative
    /// paths; semantic checks (ranges, files that must exist) run too.
    pub fn from_toml(text: &str, file: &Path) -> Result<Self, ScenarioError> {
        let err = |line, field: Option<String>, message: String| ScenarioError {
            file: file.to_path_buf(),
            line,
            field,
            message,
        };
        let de = toml::de::Deserializer::parse(text).map_err(|e| {
            err(
                e.span().map(|s| line_of(text, s.start)),
                None,
                e.message().trim().to_string(),
            )
        })?;
        let mut scenario: Scenario = serde_path_to_error::deserialize(de).map_err(|e| {
            let path = e.path().to_string();
            let inner = e.inner();
            let field = (path != "." && !path.is_empty()).then_some(path);
            let line = inner
                .span()
                .map(|s| line_of(text, s.start))
                .or_else(|| field.as_deref().and_then(|f| line_of_field(text, f)));
            err(line, field, inner.message().trim().to_string())
        })?;
        scenario
            .check(file)
            .map_err(|(field, message)| err(line_of_field(text, &field), Some(field), message))?;
        fov_mask_into_roi(
            scenario.twin.camera.fov_mask_radius_frac,
            &mut scenario.controller.roi,
        )
        .map_err(|(field, message)| err(line_of_field(text, &field), Some(field), message))?;
        Ok(scenario)
    }

    /// Reads and parses a scenario file.
    pub fn load(file: &Path) -> Result<Self, ScenarioError> {
        let text = std::fs::read_to_string(file).map_err(|e| ScenarioError {
            file: file.to_path_buf(),
            line: None,
            field: None,
            message: format!("cannot read the scenario: {e}"),
        })?;
        Self::from_toml(&text, file)
    }

    /// The folder relative paths in this scenario are resolved against.
    pub fn base_dir(file: &Path) -> PathBuf {
        file.parent()
            .map(Path::to_path_buf)
            .unwrap_or_else(|| PathBuf::from("."))
    }

    /// Semantic checks: returns the failing field and the reason.
    fn check(&self, file: &Path) -> Result<(), (String, String)> {
        let f = |field: &str, msg: String| Err((field.to_string(), msg));
        let positive = |v: f64| v.is_finite() && v > 0.0;
        if !positive(self.goal.time_limit_s) {
            return f(
                "goal.time_limit_s",
                format!("must be positive, got {}", self.goal.time_limit_s),
            );
        }
        if let Some(p) = self.goal.progress_m {
            if !positive(p) {
                return f("goal.progress_m", format!("must be positive, got {p}"));
            }
        }
        if let PhantomConfig::Mesh {
            path,
            centreline,
            scale,
        } = &self.twin.phantom
        {
            let base = Self::base_dir(file);
            let p = base.join(path);
            if !p.is_file() {
                return f(
                    "phantom.path",
                    format!("mesh file {} does not exist", p.display()),
                );
            }
            if let Some(c) = centreline {
                let c = base.join(c);
                if !c.is_file() {
                    return f(
                        "phantom.centreline",
                        format!("centreline file {} does not exist", c.display()),
                    );
                }
            }
            if !positive(*scale) {
                return f("phantom.scale", format!("must be positive, got {scale}"));
            }
        }
        let e = &self.twin.endoscope;
        for (name, v) in [
            ("endoscope.active_length_m", e.active_length_m),
            ("endoscope.passive_length_m", e.passive_length_m),
            ("endoscope.diameter_m", e.diameter_m),
            (
                "endoscope.shaft_bending_stiffness_nm2",
                e.shaft_bending_stiffness_nm2,
            ),
            (
                "endoscope.active_bending_stiffness_nm2",
                e.active_bending_stiffness_nm2,
            ),
            (
                "endoscope.torsional_stiffness_nm2",
                e.torsional_stiffness_nm2,
            ),
            (
                "endoscope.linear_density_kg_per_m",
                e.linear_density_kg_per_m,
            ),
            ("physics.dt_s", self.twin.physics.dt_s),
            ("camera.fps", self.twin.camera.fps),
            ("camera.fov_deg", self.twin.camera.fov_deg),
            ("fbg.grating_spacing_m", self.twin.fbg.grating_spacing_m),
            ("fbg.core_radius_m", self.twin.fbg.core_radius_m),
            ("fbg.rate_hz", self.twin.fbg.rate_hz),
            ("wheels.radius_m", self.twin.wheels.radius_m),
            ("tendons.pulley_radius_m", self.twin.tendons.pulley_radius_m),
        ] {
            if !positive(v) {
                return f(name, format!("must be positive and finite, got {v}"));
            }
        }
        if e.links < 4 {
            return f(
                "endoscope.links",
                format!("need at least 4 links, got {}", e.links),
            );
        }
        if !(self.twin.camera.width >= 16 && self.twin.camera.height >= 16) {
            return f(
                "camera.width",
                "camera images must be at least 16 x 16".into(),
            );
        }
        if let Some(frac) = self.twin.camera.fov_mask_radius_frac {
            endotwin_controller::roi::validate_fov_mask(frac)
                .map_err(|m| ("camera.fov_mask_radius_frac".to_string(), m))?;
        }
        if self.twin.camera.fov_deg.is_nan() || self.twin.camera.fov_deg >= 200.0 {
            return f(
                "camera.fov_deg",
                "the equidistant fisheye supports up to 200 degrees".into(),
            );
        }
        if !(self.twin.fbg.outer_cores == 3 || self.twin.fbg.outer_cores == 6) {
            return f(
                "fbg.outer_cores",
                format!("must be 3 or 6, got {}", self.twin.fbg.outer_cores),
            );
        }
        if self.twin.fbg.noise_pm.is_nan() || self.twin.fbg.noise_pm < 0.0 {
            return f("fbg.noise_pm", "must be non-negative".into());
        }
        let period = 1.0 / self.twin.camera.fps;
        let steps = period / self.twin.physics.dt_s;
        if steps < 1.0 {
            return f(
                "physics.dt_s",
                format!("must not exceed the control period 1/camera.fps = {period} s"),
            );
        }
        for i in 0..3 {
            let m = &self.twin.motors;
            if m.position_min[i].partial_cmp(&m.position_max[i]) != Some(Ordering::Less) {
                return f(
                    "motors.position_min",
                    format!("axis {}: position_min must be below position_max", i + 1),
                );
            }
            if !positive(m.velocity_max[i]) {
                return f(
                    "motors.velocity_max",
                    format!("axis {}: must be positive", i + 1),
                );
            }
        }
        for (name, v) in [
            (
                "safety.max_contact_force_n",
                self.safety.max_contact_force_n,
            ),
            ("safety.max_penetration_m", self.safety.max_penetration_m),
            (
                "safety.max_elastic_energy_j",
                self.safety.max_elastic_energy_j,
            ),
            (
                "safety.lost_lumen_timeout_s",
                self.safety.lost_lumen_timeout_s,
            ),
            (
                "safety.max_insertion_speed_m_s",
                self.safety.max_insertion_speed_m_s,
            ),
            ("safety.max_deflection_rad", self.safety.max_deflection_rad),
            (
                "safety.lost_lumen_stop_insertion_s",
                self.safety.lost_lumen_stop_insertion_s,
            ),
        ] {
            if !positive(v) {
                return f(name, format!("must be positive, got {v}"));
            }
        }
        if let Some(g) = self.goal.insertion_m {
            if !positive(g) {
                return f("goal.insertion_m", format!("must be positive, got {g}"));
            }
        }
        self.depth
            .shading
            .validate()
            .map_err(|m| ("depth.shading".to_string(), m))?;
        if let Some(h) = &self.hardware {
            h.check()?;
        }
        if !(self.safety.contact_force_window_s.is_finite()
            && self.safety.contact_force_window_s >= 0.0)
        {
            return f(
                "safety.contact_force_window_s",
                format!(
                    "must be non-negative and finite, got {}",
                    self.safety.contact_force_window_s
                ),
            );
        }
        self.safety
            .supervisor
            .validate()
            .map_err(|m| match m.split_once(": ") {
                Some((field, why)) => (field.to_string(), why.to_string()),
                None => ("safety.supervisor".to_string(), m),
            })?;
        self.faults.validate()?;
        endotwin_sim::tissue::check_config(&self.twin.tissue)
            .map_err(|e| (e.field.clone(), e.message.clone()))?;
        self.controller.validate().map_err(|m| {
            let field = m
                .split_whitespace()
                .next()
                .unwrap_or("controller")
                .trim_end_matches(':')
                .to_string();
            (field, m)
        })
    }

    /// The endoscope's elastic model as the controller knows it (from `[endoscope]`: on the
    /// robot this is the scope's datasheet).
    pub fn elastic_model(&self) -> endotwin_controller::shape::ElasticModel {
        let e = &self.twin.endoscope;
        endotwin_controller::shape::ElasticModel {
            active_bending_stiffness_nm2: e.active_bending_stiffness_nm2,
            shaft_bending_stiffness_nm2: e.shaft_bending_stiffness_nm2,
            torsional_stiffness_nm2: e.torsional_stiffness_nm2,
            active_length_m: e.active_length_m,
            sensed_length_m: e.active_length_m + e.passive_length_m,
        }
    }

    /// The control period in integer nanoseconds (1 / camera.fps).
    pub fn control_period_ns(&self) -> u64 {
        endotwin_hal::Stamp::ns_from_seconds(1.0 / self.twin.camera.fps)
    }

    /// Physics steps per control period (the period is divided into whole steps).
    pub fn physics_substeps(&self) -> u32 {
        ((1.0 / self.twin.camera.fps) / self.twin.physics.dt_s)
            .round()
            .max(1.0) as u32
    }

    /// The safety supervisor this scenario asks for (its `[safety]` limits on its motors).
    pub fn supervisor(&self) -> endotwin_controller::supervisor::Supervisor {
        self.safety.supervisor(&self.twin.motors)
    }

    /// The limits this scenario's supervisor enforces.
    pub fn safety_limits(&self) -> endotwin_controller::supervisor::SafetyLimits {
        self.safety.limits(&self.twin.motors)
    }

    /// The scenario as TOML.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("a scenario always serialises")
    }

    /// Every default, as a commented TOML file that [`Scenario::from_toml`] accepts.
    pub fn defaults_toml() -> String {
        let plain = Scenario::default().to_toml();
        let mut out = String::from(
            "# endotwin scenario: every field with its default.\n\
             # Units are SI (m, rad, s, N, J) unless the name says otherwise.\n\
             # Any field may be left out; unknown fields are an error.\n",
        );
        let mut table = String::new();
        for line in plain.lines() {
            let t = line.trim();
            if let Some(h) = t.strip_prefix('[').and_then(|l| l.strip_suffix(']')) {
                table = h.to_string();
                out.push('\n');
                if let Some(doc) = crate::field_docs::field_doc(&table) {
                    out.push_str(&format!("# {doc}\n"));
                }
                out.push_str(line);
                out.push('\n');
                continue;
            }
            if let Some((k, _)) = t.split_once('=') {
                let key = k.trim();
                let path = if table.is_empty() {
                    key.to_string()
                } else {
                    format!("{table}.{key}")
                };
                if let Some(doc) = crate::field_docs::field_doc(&path) {
                    out.push_str(&format!("# {doc}\n"));
                }
                if path == "controller.blind_straighten_gain" {
                    out.push_str("# Initial image Jacobian guess [[du/dq1, du/dq2, du/dq3], [dv/dq1, ...]] in image half-widths per\n# second at full motor speed; absent = zero weights and exploration.\n# initial_jacobian = [[0.0, 1.0, 0.0], [1.0, 0.0, 0.0]]\n");
                }
                if path == "physics.gravity_m_s2" {
                    // patient_position is unset by default, so not written: shown as an example.
                    out.push_str(line);
                    out.push('\n');
                    out.push_str(&format!(
                        "# {}\n# patient_position = \"left-lateral\"\n",
                        doc_of!("physics.patient_position")
                    ));
                    continue;
                }
                if path == "goal.time_limit_s" {
                    // progress_m is unset by default, so not written: shown as an example.
                    out.push_str(&format!(
                        "# {}\n# progress_m = 1.0\n",
                        doc_of!("goal.progress_m")
                    ));
                }
            }
            out.push_str(line);
            out.push('\n');
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::field_docs::field_doc;

    #[test]
    fn defaults_round_trip_and_are_fully_commented() {
        let text = Scenario::defaults_toml();
        let s = Scenario::from_toml(&text, Path::new("defaults.toml")).unwrap();
        assert_eq!(s, Scenario::default());
        let mut table = String::new();
        for line in Scenario::default().to_toml().lines() {
            let t = line.trim();
            if let Some(h) = t.strip_prefix('[').and_then(|l| l.strip_suffix(']')) {
                table = h.to_string();
                assert!(
                    field_doc(&table).is_some(),
                    "table `{table}` has no comment"
                );
            } else if let Some((k, _)) = t.split_once('=') {
                let path = if table.is_empty() {
                    k.trim().to_string()
                } else {
                    format!("{table}.{}", k.trim())
                };
                assert!(field_doc(&path).is_some(), "field `{path}` has no comment");
            }
        }
    }

    #[test]
    fn unknown_field_names_file_line_and_field() {
        let text = "name = \"x\"\n[camera]\nwidth = 64\nfsp = 30\n";
        let e = Scenario::from_toml(text, Path::new("bad.toml")).unwrap_err();
        assert_eq!(e.line, Some(4), "{e}");
        assert!(e.to_string().contains("bad.toml:4"), "{e}");
        assert!(e.message.contains("fsp"), "{e}");
    }

    #[test]
    fn wrong_type_names_field() {
        let text = "[camera]\nwidth = \"wide\"\n";
        let e = Scenario::from_toml(text, Path::new("bad.toml")).unwrap_err();
        assert_eq!(e.line, Some(2), "{e}");
        assert_eq!(e.field.as_deref(), Some("camera.width"), "{e}");
    }

    #[test]
    fn missing_mesh_names_field() {
        let text = "[phantom]\nkind = \"mesh\"\npath = \"nowhere.obj\"\n";
        let e = Scenario::from_toml(text, Path::new("scenarios/bad.toml")).unwrap_err();
        assert_eq!(e.field.as_deref(), Some("phantom.path"), "{e}");
        assert_eq!(e.line, Some(3), "{e}");
        assert!(e.message.contains("nowhere.obj"), "{e}");
    }

    #[test]
    fn range_errors_name_field() {
        let e = Scenario::from_toml("[camera]\nfps = -3\n", Path::new("s.toml")).unwrap_err();
        assert_eq!(e.field.as_deref(), Some("camera.fps"));
        assert_eq!(e.line, Some(2));
        let e = Scenario::from_toml("[controller]\nmu_e = 0.0\n", Path::new("s.toml")).unwrap_err();
        assert_eq!(e.field.as_deref(), Some("controller.mu_e"), "{e}");
        let e = Scenario::from_toml("seed = 1\nseed = 2\n", Path::new("s.toml")).unwrap_err();
        assert_eq!(e.line, Some(2), "{e}");
    }
}

//! Configuration of the twin: the scenario sections that `endotwin-sim` reads.
//!
//! Every struct here is plain serde data with `deny_unknown_fields` and documented SI-unit
//! defaults, so a scenario file can leave out any field and `endotwin scenario defaults`
//! can print every default back out.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

/// Which phantom the endoscope navigates.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum PhantomConfig {
    /// One of the built-in phantoms of the paper's tasks.
    Builtin {
        /// `task1` (feature-less, gentle S-curve), `task2` (feature-less, tighter curves) or
        /// `task3` (colonoscopy-training layout with haustral folds).
        name: BuiltinPhantom,
    },
    /// A phantom generated from a centreline spline and a radius profile.
    Generated(GeneratorConfig),
    /// An external triangle mesh (OBJ or STL, ASCII or binary, in metres).
    Mesh {
        /// Path of the mesh, relative to the scenario file.
        path: PathBuf,
        /// Optional centreline CSV (`x,y,z` per line, metres, entry first); extracted from the
        /// mesh when absent.
        centreline: Option<PathBuf>,
        /// Scale applied to the mesh's coordinates to get metres (e.g. 0.001 for millimetres).
        #[serde(default = "one")]
        scale: f64,
    },
}

fn one() -> f64 {
    1.0
}

impl Default for PhantomConfig {
    fn default() -> Self {
        PhantomConfig::Builtin {
            name: BuiltinPhantom::Task1,
        }
    }
}

/// The built-in phantoms.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BuiltinPhantom {
    /// Task 1: feature-less phantom, diameter 50 mm, gentle planar S-curve.
    Task1,
    /// Task 2: feature-less phantom, diameter 50 mm, a different, tighter 3-D shape.
    Task2,
    /// Task 3: colonoscopy-training phantom laid out like a human colon, with folds.
    Task3,
}

/// A generated tubular phantom.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GeneratorConfig {
    /// Centreline control points (metres, world frame), entry first. The entry is at the
    /// first point and the tube starts along the direction to the second.
    pub centreline: Vec<[f64; 3]>,
    /// Nominal lumen radius, in metres.
    pub radius_m: f64,
    /// Optional radius profile: pairs (s_m, radius_m) along the centreline's arc length,
    /// linearly interpolated; overrides `radius_m` where given.
    pub radius_profile: Vec<[f64; 2]>,
    /// Optional haustral folds (annular ridges).
    pub folds: Option<FoldConfig>,
    /// Whether the far end is closed by a cap (the caecum).
    pub closed_end: bool,
    /// Mesh resolution along the centreline, in metres per ring.
    pub ring_spacing_m: f64,
    /// Vertices per ring.
    pub ring_vertices: u32,
}

impl Default for GeneratorConfig {
    fn default() -> Self {
        Self {
            centreline: vec![
                [0.0, 0.0, 0.0],
                [0.0, 0.0, 0.4],
                [0.1, 0.0, 0.8],
                [0.1, 0.0, 1.2],
            ],
            radius_m: 0.025,
            radius_profile: Vec::new(),
            folds: None,
            closed_end: true,
            ring_spacing_m: 0.004,
            ring_vertices: 48,
        }
    }
}

/// Haustral folds: annular ridges that narrow the lumen periodically.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FoldConfig {
    /// Distance between folds along the centreline, in metres.
    pub spacing_m: f64,
    /// Radial height of a fold (how much it narrows the lumen), in metres.
    pub height_m: f64,
    /// Axial width of a fold, in metres.
    pub width_m: f64,
}

impl Default for FoldConfig {
    fn default() -> Self {
        Self {
            spacing_m: 0.05,
            height_m: 0.006,
            width_m: 0.012,
        }
    }
}

/// The endoscope's body: a discrete Cosserat rod of rigid links.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EndoscopeConfig {
    /// Length of the distal active (bending) section, in metres.
    pub active_length_m: f64,
    /// Length of the passive shaft (sensed part), in metres.
    pub passive_length_m: f64,
    /// Outer diameter, in metres.
    pub diameter_m: f64,
    /// Bending stiffness EI of the passive shaft, in N m^2.
    pub shaft_bending_stiffness_nm2: f64,
    /// Bending stiffness EI of the active section, in N m^2.
    pub active_bending_stiffness_nm2: f64,
    /// Torsional stiffness GJ, in N m^2.
    pub torsional_stiffness_nm2: f64,
    /// Mass per unit length, in kg/m.
    pub linear_density_kg_per_m: f64,
    /// Number of rigid links over the whole length (default 25, 40 mm links: discretisation
    /// error of a tip-loaded cantilever 1 / (4 N^2) = 0.04 %, 3 links in the active section,
    /// checked by `validate physics`).
    pub links: u32,
    /// Joint damping as a fraction of critical damping of one joint (dimensionless; default 0:
    /// rapier's motor damping biases the static equilibrium, about +1 % per 0.1 on the gravity
    /// sag; the links' damping against the lumen damps the rod instead).
    pub damping_ratio: f64,
    /// Length of shaft already inserted past the entry at t = 0, in metres.
    pub initial_insertion_m: f64,
    /// Roll of the scope about its own axis in the insertion drive at t = 0, in radians
    /// (0: the link frames' d2, the camera's image "down", along gravity).
    pub initial_roll_rad: f64,
    /// Deflection motor angles q1, q2 at t = 0, in radians (the tip already bent, as a
    /// clinician may leave it: the lumen then starts off the image centre). Within the motors'
    /// position limits.
    pub initial_deflection_rad: [f64; 2],
}

impl Default for EndoscopeConfig {
    fn default() -> Self {
        Self {
            active_length_m: 0.12,
            passive_length_m: 0.88,
            diameter_m: 0.013,
            shaft_bending_stiffness_nm2: 0.2,
            active_bending_stiffness_nm2: 0.02,
            torsional_stiffness_nm2: 0.15,
            linear_density_kg_per_m: 0.25,
            links: 25,
            damping_ratio: 0.0,
            initial_insertion_m: 0.15,
            initial_roll_rad: 0.0,
            initial_deflection_rad: [0.0, 0.0],
        }
    }
}

/// The tendon drive of the active section (q1, q2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TendonConfig {
    /// Radius of the motor pulley, in metres: tendon displacement = pulley radius x q.
    pub pulley_radius_m: f64,
    /// Tendon offset from the neutral axis in the active section, in metres.
    pub tendon_offset_m: f64,
    /// Slack (backlash) of each tendon pair, in metres of tendon travel.
    pub slack_m: f64,
    /// Friction hysteresis: half-width of the dead band in tendon travel, in metres.
    pub hysteresis_m: f64,
}

impl Default for TendonConfig {
    fn default() -> Self {
        Self {
            pulley_radius_m: 0.01,
            tendon_offset_m: 0.005,
            slack_m: 0.0003,
            hysteresis_m: 0.0002,
        }
    }
}

/// The dual-wheel friction insertion drive (q3).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WheelConfig {
    /// Wheel radius, in metres.
    pub radius_m: f64,
    /// Normal (squeeze) force of the wheels on the shaft, in newtons (default 40 N: a 20 N
    /// Coulomb limit; with 10 N the wheels slip at the Task 3 sigmoid, see `validate physics`).
    pub normal_force_n: f64,
    /// Coulomb friction coefficient between wheels and shaft (dimensionless).
    pub friction_coefficient: f64,
}

impl Default for WheelConfig {
    fn default() -> Self {
        Self {
            radius_m: 0.02,
            normal_force_n: 40.0,
            friction_coefficient: 0.5,
        }
    }
}

/// Physics integration and contact.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PhysicsConfig {
    /// Physics time step, in seconds (the control period is divided into whole steps).
    pub dt_s: f64,
    /// Gravity vector in the world frame, in m/s^2 (ignored when `patient_position` is set).
    pub gravity_m_s2: [f64; 3],
    /// The patient's position on the table, which sets gravity in the phantom's anatomical
    /// frame (see [`PatientPosition`]). `None`: `gravity_m_s2` as given.
    pub patient_position: Option<PatientPosition>,
    /// Coulomb friction coefficient between the endoscope and the phantom wall.
    pub wall_friction: f64,
    /// Solver iterations (rapier substeps) per step (default 2: 1 ms substeps of 2 PGS sweeps,
    /// chosen by `validate physics` and the closed loop; was 4 of one sweep).
    pub solver_iterations: u32,
}

impl Default for PhysicsConfig {
    fn default() -> Self {
        Self {
            dt_s: 0.002,
            gravity_m_s2: [0.0, -9.81, 0.0],
            patient_position: None,
            wall_friction: 0.1,
            solver_iterations: 2,
        }
    }
}

impl PhysicsConfig {
    /// Gravity in the world frame, in m/s^2: from the patient's position when it is set,
    /// `gravity_m_s2` otherwise.
    pub fn gravity(&self) -> [f64; 3] {
        match self.patient_position {
            Some(p) => p.gravity_m_s2(),
            None => self.gravity_m_s2,
        }
    }
}

/// Standard gravity, m/s^2 (CGPM 1901).
pub const STANDARD_GRAVITY_M_S2: f64 = 9.80665;

/// The patient's position during the procedure, in the phantoms' anatomical frame: the anal
/// verge at the origin, +z cranial, +y anterior, -x the patient's left (the built-in and
/// generated phantoms; a mesh phantom must be given in that frame for the names to hold).
/// Colonoscopy starts in the left lateral decubitus position as a rule, and patients are
/// turned supine or prone to pass the flexures.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PatientPosition {
    /// On the back: gravity points posterior (-y).
    Supine,
    /// On the front: gravity points anterior (+y).
    Prone,
    /// On the left side: gravity points to the patient's left (-x).
    LeftLateral,
    /// On the right side: gravity points to the patient's right (+x).
    RightLateral,
}

impl PatientPosition {
    /// Gravity in the anatomical frame, m/s^2.
    pub fn gravity_m_s2(self) -> [f64; 3] {
        let g = STANDARD_GRAVITY_M_S2;
        match self {
            PatientPosition::Supine => [0.0, -g, 0.0],
            PatientPosition::Prone => [0.0, g, 0.0],
            PatientPosition::LeftLateral => [-g, 0.0, 0.0],
            PatientPosition::RightLateral => [g, 0.0, 0.0],
        }
    }
}

/// The endoscope camera at the tip.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CameraConfig {
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Field of view across the image width, in degrees (equidistant fisheye).
    pub fov_deg: f64,
    /// Fisheye distortion coefficients k1..k4.
    pub distortion: [f64; 4],
    /// Frame rate, in frames per second (also the controller's rate).
    pub fps: f64,
    /// Standard deviation of additive sensor noise, in 8-bit grey levels (0 = none).
    pub noise_std: f64,
    /// Render adapter override: `auto`, `gl`, `vulkan`; the `ENDOTWIN_ADAPTER` environment
    /// variable takes precedence.
    pub adapter: String,
    /// Whether distant stretches of a ring-sweep phantom may be drawn from fewer rings, within
    /// a quarter-pixel bound (`render::lod`): faster on long straight views, but the frames and
    /// the true depth are then those of a slightly different mesh. Default `false`: the exact
    /// mesh in every frame.
    pub level_of_detail: bool,
    /// The round field of view of a real endoscope's image: radius as a fraction of half the
    /// image's shorter side, centred on the image; outside it the image is black and has no
    /// true depth (see [`crate::render::lens::apply_fov_mask`]), and the controller's ROI
    /// never takes a pixel there. `None` (default): the whole image is seen, as in the
    /// paper's twin.
    pub fov_mask_radius_frac: Option<f64>,
}

impl Default for CameraConfig {
    fn default() -> Self {
        Self {
            width: 128,
            height: 128,
            fov_deg: 140.0,
            distortion: [0.0; 4],
            fps: 30.0,
            noise_std: 1.0,
            adapter: "auto".into(),
            level_of_detail: false,
            fov_mask_radius_frac: None,
        }
    }
}

/// Lights at the tip, beside the lens.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LightConfig {
    /// Number of light guides around the lens.
    pub count: u32,
    /// Distance of each light from the lens centre, in metres.
    pub offset_m: f64,
    /// Radiant intensity scale (dimensionless; 1 gives a well-exposed wall at 20 mm).
    pub intensity: f64,
    /// Specular weight for wet mucosa (0 = matte).
    pub specular: f64,
    /// Specular exponent (shininess).
    pub shininess: f64,
    /// Vignetting strength (0 = none, 1 = dark corners).
    pub vignetting: f64,
}

impl Default for LightConfig {
    fn default() -> Self {
        Self {
            count: 2,
            offset_m: 0.004,
            intensity: 1.0,
            specular: 0.3,
            shininess: 40.0,
            vignetting: 0.3,
        }
    }
}

/// Surface appearance of the phantom.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Material {
    /// Plain pinkish silicone (Tasks 1 and 2).
    Silicone,
    /// Mucosa with a procedural texture of vessels and folds (Task 3).
    Mucosa,
}

/// The multi-core FBG shape-sensing fibre.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FibreConfig {
    /// Number of outer cores (3 or 6) around the central core.
    pub outer_cores: u32,
    /// Radius of the outer cores from the fibre axis, in metres.
    pub core_radius_m: f64,
    /// Helical spin of the outer cores, in turns per metre (0 = straight cores).
    pub spin_turns_per_m: f64,
    /// Grating spacing along the fibre, in metres.
    pub grating_spacing_m: f64,
    /// Base Bragg wavelength of the first grating, in nanometres.
    pub base_wavelength_nm: f64,
    /// Effective photo-elastic coefficient p_e.
    pub photoelastic: f64,
    /// Thermal coefficient alpha + xi, per kelvin.
    pub thermal_per_k: f64,
    /// White wavelength noise (standard deviation), in picometres.
    pub noise_pm: f64,
    /// Common-mode temperature drift rate, in kelvin per second.
    pub temperature_drift_k_per_s: f64,
    /// Indices of gratings that never report a peak.
    pub dropped_gratings: Vec<usize>,
    /// Interrogator sample rate, in hertz.
    pub rate_hz: f64,
}

impl Default for FibreConfig {
    fn default() -> Self {
        Self {
            outer_cores: 3,
            core_radius_m: 35e-6,
            spin_turns_per_m: 50.0,
            grating_spacing_m: 0.01,
            base_wavelength_nm: 1530.0,
            photoelastic: 0.22,
            thermal_per_k: 6.7e-6,
            noise_pm: 1.0,
            temperature_drift_k_per_s: 0.0,
            dropped_gratings: Vec::new(),
            rate_hz: 1000.0,
        }
    }
}

/// How the phantom's wall answers the scope.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WallModel {
    /// A fixed rapier trimesh (the silicone tubes of Tasks 1 and 2: stiff, bolted down).
    #[default]
    Rigid,
    /// A compliant wall around a mobile, tethered centreline ([`crate::tissue`]).
    Compliant,
}

impl WallModel {
    /// The name used in scenarios and outputs.
    pub fn as_str(self) -> &'static str {
        match self {
            WallModel::Rigid => "rigid",
            WallModel::Compliant => "compliant",
        }
    }
}

/// Mechanics of the colon (`[tissue]`): wall compliance and the tethers of its centreline.
///
/// Stiffness and damping that scale with the colon's length are given per metre of centreline
/// and spread over the model's nodes, so the node spacing does not change the physics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TissueConfig {
    /// `rigid` (default) or `compliant`.
    pub model: WallModel,
    /// Local stiffness of the wall under one contact patch (one scope link), in N/m. Default
    /// 1500 N/m = 1.5 N/mm, inside the 0.7-2.4 N/mm measured by indentation of porcine colon
    /// (J. Mech. Behav. Biomed. Mater. 91:139, 2019).
    pub wall_stiffness_n_per_m: f64,
    /// Viscous damping of the wall's indentation (Kelvin-Voigt), in N s/m. Default 2 N s/m:
    /// relaxation time c / k = 1.3 ms. The tissue's own creep (seconds) is slower; a larger c
    /// acting on a 10 g link at the 2 ms physics step would be unstable (c dt / m < 1 needed),
    /// so the twin's wall is nearly elastic. Each step the damping force is also capped at what
    /// would stop the link's normal motion within one step.
    pub wall_damping_n_s_per_m: f64,
    /// Spacing of the centreline's mechanical nodes, in metres.
    pub node_spacing_m: f64,
    /// Angle bins of the wall state around each node (the wall's yield is kept per node and bin).
    pub angle_bins: u32,
    /// Tether stiffness of arc length not covered by `segments`, per metre of colon, in N/m^2.
    pub tether_stiffness_n_per_m2: f64,
    /// Viscous drag of the colon's centreline against the abdomen, per metre of colon, in
    /// N s/m^2 (a model parameter, no measurement: it sets the time the displaced colon takes
    /// to return, c / k, about 1 s on the sigmoid with the defaults).
    pub drag_n_s_per_m2: f64,
    /// Axial tension of the colon that couples neighbouring nodes (a string under tension T:
    /// link stiffness T / spacing), in N.
    pub chain_tension_n: f64,
    /// Flexural rigidity of the colon as a tube, in N m^2 (0: a string, tension only). Default
    /// [`COLON_BENDING_STIFFNESS_N_M2`]. It spreads a patch's load along the centreline, so a
    /// scope pushed into a bend rounds the colon instead of tenting it into a corner.
    pub bending_stiffness_n_m2: f64,
    /// Gas pressure in the lumen, in Pa, which sets the bending moment at which the colon
    /// wrinkles: an inflated thin tube carries M_w = p pi r^3 / 2 before its compressed side
    /// goes slack (Comer and Levy, AIAA J. 1:1652, 1963); past it the twin's colon bends at
    /// that moment. Default [`INSUFFLATION_PRESSURE_PA`].
    pub insufflation_pressure_pa: f64,
    /// Tissue parameters by labelled arc length ranges (rectum, sigmoid, descending,
    /// transverse, ascending, caecum); the first range that contains an arc length applies.
    pub segments: Vec<TissueSegment>,
}

impl Default for TissueConfig {
    fn default() -> Self {
        Self {
            model: WallModel::Rigid,
            wall_stiffness_n_per_m: 1500.0,
            wall_damping_n_s_per_m: 2.0,
            node_spacing_m: 0.02,
            angle_bins: 16,
            tether_stiffness_n_per_m2: RETROPERITONEAL_TETHER_N_PER_M2,
            drag_n_s_per_m2: 100.0,
            chain_tension_n: 0.5,
            bending_stiffness_n_m2: COLON_BENDING_STIFFNESS_N_M2,
            insufflation_pressure_pa: INSUFFLATION_PRESSURE_PA,
            segments: Vec::new(),
        }
    }
}

/// Flexural rigidity of the colon, N m^2: a thin-walled tube, EI = E pi r^3 t, with the
/// low-strain longitudinal modulus of porcine intestine E = 307 kPa (Terry et al., Int. J.
/// Exp. Comput. Biomech. 2:4, 2014, biaxial tests, low-modulus region), wall thickness
/// t = 1.5 mm (a distended colon's wall is under 3 mm, typically 1-2 mm; Macari and Balthazar,
/// AJR 176:1105, 2001) and lumen radius r = 25 mm: 0.023 N m^2, about two thirds of a
/// colonoscope's insertion tube. An upper estimate for small bends: a soft thin tube ovalises
/// and folds (Brazier) once bent to a radius of the order of r^2 / t, which the linear model
/// does not represent.
pub const COLON_BENDING_STIFFNESS_N_M2: f64 = 0.023;

/// Intraluminal pressure during colonoscopy with the tip free in the lumen, Pa: 9 mmHg, the
/// low end of the 9-57 mmHg measured in 34 patients (Kozarek et al., Gastroenterology 78:7,
/// 1980). The low end: a colon kept softer than insufflation may make it, not stiffer.
pub const INSUFFLATION_PRESSURE_PA: f64 = 9.0 * 133.322;

/// Tether stiffness of the retroperitoneal colon (rectum, descending, ascending), N/m per metre
/// of colon: 1 N spread over 0.1 m moves it 1 mm. An order-of-magnitude estimate, not a
/// measurement (no published in-vivo measurement of the attachment stiffness was found; FEA
/// models of the whole colon, e.g. Evans and Dogramadzi, AIP Advances 14:025112, 2024, fix these
/// segments outright): these segments are fused to the posterior abdominal wall.
pub const RETROPERITONEAL_TETHER_N_PER_M2: f64 = 10_000.0;

/// Tether stiffness of the colon on its mesentery (sigmoid, transverse), N/m per metre of
/// colon. An estimate, not a measurement: chosen so that a few newtons of push displace a
/// 0.4 m sigmoid by about 0.1 m (k = 100 N/m^2 x 0.4 m = 40 N/m: 4 N give 0.1 m), the scale of
/// the loops seen in colonoscopy (Shah et al., Gastrointest. Endosc. 52:1, 2000), under the
/// pushing forces measured in vivo (below 10 N 95 % of the time, doi 10.1067/mge.2000.107218).
pub const MESENTERIC_TETHER_N_PER_M2: f64 = 100.0;

/// Tissue parameters of one labelled range of arc length along the phantom's centreline.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TissueSegment {
    /// Anatomical label (`rectum`, `sigmoid`, `descending`, `transverse`, `ascending`,
    /// `caecum`, or any name).
    pub label: String,
    /// Start of the range, arc length from the entry, in metres.
    pub s_start_m: f64,
    /// End of the range, in metres.
    pub s_end_m: f64,
    /// Tether stiffness per metre of colon, in N/m^2.
    pub tether_stiffness_n_per_m2: f64,
    /// Wall stiffness of this range, in N/m (absent: `tissue.wall_stiffness_n_per_m`).
    pub wall_stiffness_n_per_m: Option<f64>,
}

impl Default for TissueSegment {
    fn default() -> Self {
        Self {
            label: String::new(),
            s_start_m: 0.0,
            s_end_m: 0.0,
            tether_stiffness_n_per_m2: RETROPERITONEAL_TETHER_N_PER_M2,
            wall_stiffness_n_per_m: None,
        }
    }
}

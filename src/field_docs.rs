//! The one-line comments of `endotwin scenario defaults`: every scenario field's doc, written
//! once, here, for every section (the twin's, the controller's, safety, faults). A `*` segment
//! stands for any one table name (`faults.*.start_s`: every fault's onset). Tests check that
//! every field of the default scenario has an entry. The root package's own sections (goal,
//! safety, depth, faults) take their rustdoc from here too, through `doc_of!`; the twin's and
//! the controller's structs live in crates below this one and keep their own rustdoc.

/// Defines [`FIELD_DOCS`] and `doc_of!`, the same text as a literal for `#[doc = ...]`, from
/// one list.
macro_rules! field_docs {
    ($($path:tt => $doc:tt,)*) => {
        /// `(dotted field path, one-line doc)`, in file order.
        pub const FIELD_DOCS: &[(&str, &str)] = &[$(($path, $doc)),*];

        /// The doc of one field of [`FIELD_DOCS`] as a string literal, for the rustdoc of the
        /// root package's own config structs (`#[doc = doc_of!("goal.time_limit_s")]`): their
        /// API docs and the defaults' comments are one text.
        macro_rules! doc_of {
            $(($path) => { $doc };)*
        }
    };
}

field_docs! {
    "name" => "A short name for outputs.",
    "seed" => "Seed of the scenario's one random generator (PCG64; all draws derive from it).",
    "goal" => "Success criterion and time limit.",
    "goal.time_limit_s" => "Time limit, simulated seconds.",
    "goal.progress_m" => "Arc length (m) along the centreline to reach; default: the phantom's own goal.",
    "goal.insertion_m" => "Robot only: encoder insertion q3 (m) that ends a session successfully (the robot has no ground-truth progress); unset: run to the time limit or a stop.",
    "safety" => "Safety supervisor limits; breaking one ends the run as a failure.",
    "safety.max_contact_force_n" => "Largest wall contact force on any link (twin only), N, sustained over the window below.",
    "safety.contact_force_window_s" => "Averaging window of the contact force before its limit applies, s (0 = each step).",
    "safety.max_penetration_m" => "Largest penetration into the wall (twin only), m.",
    "safety.max_elastic_energy_j" => "Largest total elastic energy, J.",
    "safety.lost_lumen_timeout_s" => "Seconds without a lumen after which the run stops safely.",
    "safety.lost_lumen_stop_insertion_s" => "Robot only: seconds without a lumen after which insertion stops until it is found again.",
    "safety.max_insertion_speed_m_s" => "Largest insertion speed the supervisor sends, m/s.",
    "safety.max_deflection_rad" => "Deflection range the supervisor keeps, |q1|, |q2| <= this, rad.",
    "safety.supervisor" => "Supervisor fault detection and responses (see endotwin_controller::supervisor).",
    "safety.supervisor.vision_hold_s" => "Seconds on the navigator's prediction without a usable frame before the motors are held.",
    "safety.supervisor.degraded_insertion_scale" => "Insertion speed factor while degraded (dropped frames, glitches, lagging axis).",
    "safety.supervisor.lost_retract_after_s" => "Seconds without a lumen (camera working) before retracting to re-search.",
    "safety.supervisor.retract_speed_m_s" => "Retraction speed while re-searching, m/s.",
    "safety.supervisor.retract_distance_m" => "Longest retraction per lost-lumen episode, m.",
    "safety.supervisor.blackout_mean_grey" => "A frame darker than this mean grey level (0..255) is a blackout.",
    "safety.supervisor.saturated_fraction" => "A frame with more saturated pixels than this fraction is glare.",
    "safety.supervisor.frozen_motion" => "An identical frame after the motors moved more than this (rad or m) is frozen.",
    "safety.supervisor.fbg_min_valid_fraction" => "FBG samples with fewer valid gratings than this fraction are dropped.",
    "safety.supervisor.fbg_jump_pm" => "FBG samples whose median change from the sample before exceeds this (pm, plus the rate term) are dropped.",
    "safety.supervisor.fbg_jump_rate_pm_s" => "Change per second of gap between FBG samples admitted by the jump test, pm/s.",
    "safety.supervisor.fbg_drift_pm" => "Common-mode FBG shift (pm) reported as temperature drift.",
    "safety.supervisor.stall_detect_s" => "An axis commanded but not moving this long has stalled: halt, s.",
    "safety.supervisor.lag_detect_s" => "An axis lagging its command this long slows insertion (latency), s.",
    "safety.supervisor.encoder_jump_factor" => "Position jumps above this multiple of (speed limit x period) + 1e-3 are glitches.",
    "safety.supervisor.motor_timeout_s" => "Seconds without a plausible motor reading before halting.",
    "safety.supervisor.energy_slow_fraction" => "Above this fraction of the energy limit, insertion stops.",
    "phantom" => "The phantom: kind = builtin (name = task1|task2|task3), generated, or mesh (path, centreline, scale).",
    "phantom.kind" => "builtin, generated or mesh.",
    "phantom.name" => "Built-in phantom: task1, task2 or task3.",
    "endoscope" => "The endoscope: a discrete Cosserat rod of rigid links.",
    "endoscope.active_length_m" => "Distal active (bending) section length, m.",
    "endoscope.passive_length_m" => "Passive shaft length (sensed), m.",
    "endoscope.diameter_m" => "Outer diameter, m.",
    "endoscope.shaft_bending_stiffness_nm2" => "Bending stiffness EI of the shaft, N m^2.",
    "endoscope.active_bending_stiffness_nm2" => "Bending stiffness EI of the active section, N m^2.",
    "endoscope.torsional_stiffness_nm2" => "Torsional stiffness GJ, N m^2.",
    "endoscope.linear_density_kg_per_m" => "Mass per unit length, kg/m.",
    "endoscope.links" => "Number of rigid links.",
    "endoscope.damping_ratio" => "Joint damping, fraction of critical.",
    "endoscope.initial_insertion_m" => "Shaft already inserted at t = 0, m.",
    "endoscope.initial_roll_rad" => "Roll of the scope about its axis in the drive at t = 0, rad (0: image down = gravity).",
    "endoscope.initial_deflection_rad" => "Deflection motor angles [q1, q2] at t = 0, rad (the tip already bent; within the motor limits).",
    "tendons" => "Tendon drive of the active section (q1 up/down, q2 left/right).",
    "tendons.pulley_radius_m" => "Motor pulley radius: tendon travel = radius x q, m.",
    "tendons.tendon_offset_m" => "Tendon offset from the neutral axis, m.",
    "tendons.slack_m" => "Tendon slack (backlash), m of tendon travel.",
    "tendons.hysteresis_m" => "Friction hysteresis half-width, m of tendon travel.",
    "wheels" => "Dual-wheel friction insertion drive (q3).",
    "wheels.radius_m" => "Wheel radius, m.",
    "wheels.normal_force_n" => "Squeeze force of the wheels on the shaft, N.",
    "wheels.friction_coefficient" => "Wheel-shaft Coulomb friction coefficient.",
    "physics" => "Physics integration and contact.",
    "physics.dt_s" => "Physics time step, s (the control period is split into whole steps).",
    "physics.gravity_m_s2" => "Gravity, world frame, m/s^2 (ignored when patient_position is set).",
    "physics.patient_position" => "supine, prone, left-lateral or right-lateral: gravity in the phantom's anatomical frame (+y anterior, -x the patient's left, +z cranial).",
    "physics.wall_friction" => "Endoscope-wall Coulomb friction coefficient.",
    "physics.solver_iterations" => "Solver iterations per step.",
    "tissue" => "Tissue mechanics of the phantom: rigid trimesh, or a compliant wall on a mobile, tethered colon (sim/src/tissue).",
    "tissue.model" => "rigid (fixed wall) or compliant (Kelvin-Voigt wall around a tethered centreline).",
    "tissue.wall_stiffness_n_per_m" => "Wall stiffness per contact patch (one link), N/m (porcine colon 700-2400 N/m, JMBBM 91:139, 2019).",
    "tissue.wall_damping_n_s_per_m" => "Wall damping (Kelvin-Voigt), N s/m.",
    "tissue.node_spacing_m" => "Spacing of the colon's centreline nodes, m.",
    "tissue.angle_bins" => "Angle bins of the wall's local yield around each node.",
    "tissue.tether_stiffness_n_per_m2" => "Tether stiffness outside the labelled segments, N/m per m of colon (retroperitoneal: nearly fixed).",
    "tissue.drag_n_s_per_m2" => "Viscous drag of the centreline against the abdomen, N s/m per m of colon.",
    "tissue.chain_tension_n" => "Axial tension coupling neighbouring nodes, N.",
    "tissue.insufflation_pressure_pa" => "Gas pressure in the lumen, Pa; the colon wrinkles at the moment p pi r^3 / 2 (default 9 mmHg, Kozarek 1980).",
    "tissue.bending_stiffness_n_m2" => "Flexural rigidity of the colon as a tube, N m^2 (0: a string; default from E = 307 kPa, wall 1.5 mm, radius 25 mm).",
    "tissue.segments" => "Labelled arc length ranges: label, s_start_m, s_end_m, tether_stiffness_n_per_m2, optional wall_stiffness_n_per_m.",
    "camera" => "The tip camera (equidistant fisheye); its fps is the control rate.",
    "camera.width" => "Image width, pixels.",
    "camera.height" => "Image height, pixels.",
    "camera.fov_deg" => "Field of view across the width, degrees.",
    "camera.distortion" => "Fisheye distortion k1..k4.",
    "camera.fps" => "Frame rate = control rate, Hz.",
    "camera.noise_std" => "Sensor noise standard deviation, 8-bit grey levels.",
    "camera.adapter" => "Render adapter: auto, gl or vulkan (env ENDOTWIN_ADAPTER overrides).",
    "camera.fov_mask_radius_frac" => "Round field of view of the image (a real scope's black border): radius / half the shorter side; pixels outside are black, have no true depth and are never ROI candidates. Unset: none.",
    "camera.level_of_detail" => "Draw distant stretches of a builtin or generated phantom from fewer rings (image shift <= 0.25 px; Task 1 frames 4.7 -> 3.6 ms); false = the exact mesh in every frame.",
    "lights" => "Light guides at the tip beside the lens.",
    "lights.count" => "Number of lights.",
    "lights.offset_m" => "Distance of each light from the lens centre, m.",
    "lights.intensity" => "Intensity scale (1 exposes a wall at 20 mm well).",
    "lights.specular" => "Specular weight (wet mucosa).",
    "lights.shininess" => "Specular exponent.",
    "lights.vignetting" => "Vignetting strength, 0..1.",
    "fbg" => "The multi-core FBG shape-sensing fibre.",
    "fbg.outer_cores" => "Outer cores around the central core: 3 or 6.",
    "fbg.core_radius_m" => "Outer core radius from the fibre axis, m.",
    "fbg.spin_turns_per_m" => "Helical spin of the outer cores, turns/m (0 = straight).",
    "fbg.grating_spacing_m" => "Grating spacing, m.",
    "fbg.base_wavelength_nm" => "Base Bragg wavelength, nm.",
    "fbg.photoelastic" => "Effective photo-elastic coefficient p_e.",
    "fbg.thermal_per_k" => "Thermal coefficient alpha + xi, 1/K.",
    "fbg.noise_pm" => "White wavelength noise (std), pm.",
    "fbg.temperature_drift_k_per_s" => "Common-mode temperature drift, K/s.",
    "fbg.dropped_gratings" => "Indices of gratings that never report a peak.",
    "fbg.rate_hz" => "Interrogator sample rate, Hz.",
    "motors" => "Motor limits for q = [q1 rad, q2 rad, q3 m].",
    "motors.position_min" => "Lower position limits [rad, rad, m].",
    "motors.position_max" => "Upper position limits [rad, rad, m].",
    "motors.velocity_max" => "Speed limits [rad/s, rad/s, m/s].",
    "controller" => "Controller parameters (paper section IV.A defaults).",
    "controller.method" => "Controller: blind, centroid, velocity-law, visual-mpc (alias no-planning) or planning.",
    "controller.insertion_mode" => "Who decides insertion: optimised (the MPC, the paper's) or shared-policy (the shared policy's speed).",
    "controller.centroid_gain" => "k_p of the centroid law (normalised speed per normalised image error).",
    "controller.centroid_jacobian" => "Fixed calibrated 2x2 image Jacobian of the deflection axes that the centroid law inverts.",
    "controller.blind_straighten_gain" => "k_s of the blind law: pull of q1, q2 to 0, 1/s.",
    "controller.mpc.image_half_width_mm" => "MPC: sensor half-width h, mm (image error in mm = h e_n).",
    "controller.mpc.progress_weight_mm2" => "MPC: progress term rho_p (u3 - u3_ref)^2, mm^2; the same in both MPCs.",
    "controller.mu_e" => "mu_e, tracking-error weight in the adaptation law (eq. adaptive).",
    "controller.mu_y" => "mu_y, image-flow-error weight in the adaptation law (eq. adaptive).",
    "controller.gamma_w_inv" => "Diagonal of Gamma_W^-1, adaptation gain (eq. adaptive).",
    "controller.adapt_law" => "Update form of eq. adaptive: gradient (the paper's, default) or normalised (implicit Euler / NLMS, stable at any gain; opt-in).",
    "controller.gamma_w_inv_servo" => "Gamma_W^-1 while the servo runs (no exploration; unset = gamma_w_inv).",
    "controller.shape_gamma_inv" => "Gamma^-1 of the shape predictor's J_s networks (unset = gamma_w_inv).",
    "controller.neurons" => "xi, RBF neurons per network.",
    "controller.mu_c" => "mu_c, gain of the velocity law qdot = -mu_c J^+ e.",
    "controller.mpc.horizon" => "Phi, MPC horizon.",
    "controller.mpc.eta_scale" => "eta_k = eta_scale / 2^k.",
    "controller.mpc.lambda_scale" => "lambda_k = lambda_scale / 2^(k+1).",
    "controller.mpc" => "The MPC: horizon Phi, weights eta_k and lambda_k (paper), our regularisers, clarabel settings.",
    "controller.insertion" => "Insertion: q3dot_max and the shared policy (blind, centroid; every method in shared-policy mode).",
    "controller.insertion.max_speed_m_s" => "q3dot_max, the MPC's insertion bound, and the policy's speed when centred, m/s.",
    "controller.insertion.centred_error" => "Normalised error below which insertion runs at full speed.",
    "controller.insertion.stop_error" => "Normalised error above which insertion stops.",
    "controller.rbf_half_range_rad" => "Half-width of the q1, q2 box the RBF centres span, rad (the range the tip uses).",
    "controller.rbf_width" => "Width of the Gaussian RBFs in normalised motor coordinates (3 x 3 grid of centres).",
    "controller.weight_leak" => "Leakage (1/s) of the adaptation towards the initial weights (0 = the paper's law).",
    "controller.weight_bound" => "Bound on the norm of each network's weights (projection).",
    "controller.pinv_sigma_min" => "Singular-value floor of the guarded pseudo-inverse (damped below it).",
    "controller.explore_sigma" => "sigma_min of the learned Jacobian below which the controller explores.",
    "controller.explore_amplitude" => "Exploration amplitude, fraction of the deflection speed limits.",
    "controller.explore_period_s" => "Exploration dither period, s.",
    "controller.explore_stop" => "When exploration ends: sigma (sigma_min threshold only, default) or converged (relative change of J over a dither pattern; opt-in).",
    "controller.explore_tolerance" => "converged: relative change of the learned Jacobian over one period that ends exploration.",
    "controller.explore_max_s" => "converged: longest exploration, s.",
    "controller.explore_again" => "Explore again when a learned Jacobian collapses (off: a tip held by the wall looks like a collapse).",
    "controller.default_dt_s" => "MPC prediction interval when the step period is unknown, s.",
    "controller.mpc.energy_scale_j" => "MPC: E_s, energy change per step (J) costing as much as 1 mm of image error.",
    "controller.mpc.effort_weight" => "MPC: regulariser on the deflection effort, mm^2.",
    "controller.mpc.smooth_weight" => "MPC: regulariser on speed changes between stages, mm^2.",
    "controller.mpc.servo_time_constant_s" => "MPC: the servo's closed-loop time constant, s; rescales effort_weight and smooth_weight to the learned Jacobian every step (unset: the weights as given).",
    "controller.mpc.sqp_iters" => "MPC: most QPs per step (sequential linearisation).",
    "controller.mpc.sqp_tol" => "MPC: QP sequence stops below this change of normalised speed.",
    "controller.mpc.solver_max_iter" => "MPC: clarabel iteration limit per QP.",
    "controller.mpc.solver_tol" => "MPC: clarabel gap and feasibility tolerances.",
    "controller.mpc.solver_equilibrate" => "MPC: whether clarabel equilibrates the data.",
    "controller.shape_cell_m" => "Shape predictor grid cell length, m.",
    "controller.shape_process_var" => "Kalman process variance per shape prediction, (1/m)^2.",
    "controller.shape_measurement_var" => "Kalman measurement variance of FBG curvature, (1/m)^2.",
    "controller.insertion.require_jacobian" => "Hold insertion while the learned Jacobian is not yet usable.",
    "controller.reduction" => "Loop reduction (beyond the paper; off by default): withdraw the shaft when the FBG follow-the-leader detector sees it loop, the image servo keeping the lumen.",
    "controller.reduction.enabled" => "Whether the loop-reduction supervisor runs (the experiment's <method>+reduce controllers turn it on).",
    "controller.reduction.low_efficiency" => "Follow-the-leader efficiency below which the shaft counts as looping.",
    "controller.reduction.trigger_insertion_m" => "Insertion with low efficiency (from one window before the first low reading) that starts a withdrawal, m.",
    "controller.reduction.withdraw_m" => "Shaft withdrawn per reduction, m.",
    "controller.reduction.withdraw_speed_m_s" => "Withdrawal speed, m/s.",
    "controller.reduction.cooldown_insertion_m" => "Re-insertion after a withdrawal before the detector is re-armed, m.",
    "controller.reduction.max_count" => "Most withdrawals per run.",
    "controller.reduction.window_m" => "Insertion window of the follow-the-leader detector, m.",
    "controller.reduction.step_m" => "Arc-length step at which the detector compares shapes, m.",
    "controller.held_tip" => "Held-tip guard (beyond the paper; off by default): no deeper deflection while the FBG shows the bending section not following its tendons.",
    "controller.held_tip.enabled" => "Whether the held-tip guard runs.",
    "controller.held_tip.curvature_per_rad" => "Curvature of the free active section per radian of deflection motor (the tendon drive's calibration; required when enabled), 1/(m rad).",
    "controller.held_tip.min_deflection_rad" => "Deflection |q| under which the guard never acts, rad.",
    "controller.held_tip.follow_ratio" => "The tip counts as held while its FBG curvature is below this fraction of the calibrated one.",
    "controller.held_tip.confirm_s" => "How long the tip must lag before the guard acts, s.",
    "controller.roi" => "Region of interest (deepest 5 % of pixels, largest 8-connected component).",
    "controller.roi.deep_fraction" => "Fraction of pixels in the deep set.",
    "controller.roi.min_contrast" => "Minimum relative depth contrast for a lumen to count as found.",
    "controller.roi.smoothing" => "Low-pass gain of the feature y.",
    "controller.roi.jump_fraction" => "Jumps longer than this fraction of the width need confirmation.",
    "controller.roi.jump_confirm_frames" => "Frames a jump must persist.",
    "controller.roi.desired" => "Desired point p_d as fractions of (width, height).",
    "shape_sensing" => "The controller's FBG shape sensing: Kalman filter over curvature and torsion per grating.",
    "shape_sensing.wavelength_noise_pm" => "Assumed interrogator wavelength noise (std), pm.",
    "shape_sensing.kappa_process_per_m_sqrt_s" => "Random-walk intensity of each curvature component, (1/m)/sqrt(s).",
    "shape_sensing.tau_process_rad_per_m_sqrt_s" => "Random-walk intensity of the torsion, (rad/m)/sqrt(s).",
    "shape_sensing.tau_accel_rad_per_m_s15" => "White-noise acceleration of the torsion, (rad/m)/s^1.5.",
    "shape_sensing.gate_sigma" => "Outlier gate, one-sided normal quantile (3.09 = 99.9 %).",
    "shape_sensing.max_rejections" => "Gated measurements in a row after which a grating's filter restarts.",
    "shape_sensing.tau_window_gratings" => "Gratings (odd) over which torsion is averaged before filtering.",
    "shape_sensing.max_carry_samples" => "Samples a dropped grating carries its prediction before interpolation.",
    "shape_sensing.integration_substeps" => "Frame integration sub-steps per node interval.",
    "shape_sensing.nominal_dt_s" => "Time step assumed when stamps do not advance, s.",
    "depth" => "Depth source for the controller.",
    "depth.source" => "vden (network), shading (inverse-square light falloff, classical; robot-ready) or oracle (renderer truth, sim-only; named oracle in outputs).",
    "depth.model" => "ONNX model path (default: the 8-bit assets/vden-small-int8.onnx; the float assets/vden-small.onnx is 0.1-0.2 points of deep-region IoU better and about 1.6 times slower).",
    "depth.threads" => "ONNX Runtime threads.",
    "depth.shading" => "The shading estimator's camera model (endotwin_controller::shading_depth).",
    "depth.shading.gamma" => "Exponent of the camera's transfer curve: linear intensity = (value / 255)^gamma.",
    "depth.shading.vignetting" => "Radial vignetting to undo, k in 1 - k rho^2 (0 = none).",
    "depth.shading.blur_fraction" => "Box-blur radius as a fraction of the image width (0 = no blur).",
    "depth.shading.min_intensity" => "Floor of the linear intensity before 1 / sqrt(I) (bounds the depth of black pixels).",
    "faults" => "Fault injection (all off by default). Each fault: start_s, duration_s (0 = off), rate_per_s (0 = one episode; > 0 = random onsets from the stream faults.<name>).",
    "faults.camera_drop" => "Camera frames that never arrive.",
    "faults.camera_freeze" => "The camera re-delivers its last image with new stamps.",
    "faults.camera_blackout" => "Black images.",
    "faults.camera_saturation" => "Specular glare: a saturated disc over part of the image.",
    "faults.fbg_dropout" => "FBG gratings without a peak (NaN, invalid).",
    "faults.fbg_noise" => "A burst of FBG wavelength noise.",
    "faults.fbg_drift" => "Common-mode temperature drift of the fibre.",
    "faults.fbg_non_finite" => "NaN / infinite wavelengths flagged valid (a corrupt driver).",
    "faults.motor_stall" => "A motor that does not follow its command (the twin blocks it).",
    "faults.wheel_slip" => "Insertion wheels losing grip (the twin reduces mu N).",
    "faults.encoder_glitch" => "Encoder readings that jump or are non-finite.",
    "faults.command_latency" => "Commands reaching the motors late.",
    "faults.*.start_s" => "Onset of the first (or only) episode, simulated s.",
    "faults.*.duration_s" => "Length of each episode, s (0 = off).",
    "faults.*.rate_per_s" => "Random onsets per second from start_s on (0 = one episode at start_s).",
    "faults.camera_drop.probability" => "Probability that a frame due in an episode is lost.",
    "faults.camera_saturation.fraction" => "Fraction of the image area saturated.",
    "faults.fbg_dropout.fraction" => "Fraction of the gratings lost in each sample.",
    "faults.fbg_noise.noise_pm" => "Added white noise (std), pm.",
    "faults.fbg_drift.pm_per_s" => "Drift rate on every grating, pm/s (about 10 pm per K).",
    "faults.fbg_non_finite.probability" => "Probability per sample.",
    "faults.motor_stall.axis" => "Axis: 1 (q1), 2 (q2) or 3 (insertion).",
    "faults.wheel_slip.grip" => "Remaining grip, fraction of the configured mu N.",
    "faults.encoder_glitch.axis" => "Axis: 1, 2 or 3.",
    "faults.encoder_glitch.probability" => "Probability per reading in an episode.",
    "faults.encoder_glitch.jump" => "Size of a jump, rad (m for axis 3).",
    "faults.encoder_glitch.non_finite" => "Glitches read NaN / infinity instead of a jump.",
    "faults.command_latency.latency_s" => "Extra delay of every command, s.",
}

/// The doc of a dotted field path (`camera.fps`) or table (`camera`): an exact entry, else
/// one with `*` segments that match.
pub fn field_doc(path: &str) -> Option<&'static str> {
    let exact = FIELD_DOCS.iter().find(|(p, _)| *p == path);
    exact
        .or_else(|| {
            FIELD_DOCS.iter().find(|(p, _)| {
                p.contains('*')
                    && p.split('.').count() == path.split('.').count()
                    && p.split('.')
                        .zip(path.split('.'))
                        .all(|(a, b)| a == "*" || a == b)
            })
        })
        .map(|(_, doc)| *doc)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paths_are_unique_and_wildcards_match_one_segment() {
        for (i, (p, _)) in FIELD_DOCS.iter().enumerate() {
            assert!(
                FIELD_DOCS[..i].iter().all(|(q, _)| q != p),
                "`{p}` is documented twice"
            );
        }
        assert!(field_doc("faults.wheel_slip.start_s").is_some());
        assert_eq!(field_doc("faults.start_s"), None);
        assert_eq!(field_doc("camera.nope"), None);
        assert_eq!(
            field_doc("camera.fps"),
            Some("Frame rate = control rate, Hz.")
        );
    }
}

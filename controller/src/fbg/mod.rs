//! FBG proprioception: from the interrogator's wavelengths to the 3-D shape and the elastic
//! energy of the whole sensed length (paper section III.A, "FBG-based Proprioception of
//! Elastic Potential Energy", and its reference lu2021robust).
//!
//! The pipeline of [`FbgShapeSensor::update`]:
//!
//! 1. wavelengths -> normalised shifts `y = (lambda / lambda0 - 1) / (1 - p_e)` ([`strain`]);
//! 2. per grating, weighted least squares over the usable cores for `[kappa1, kappa2, tau, c]`,
//!    where `c` (axial strain plus temperature, common to all cores) is pinned by the central
//!    core: this is the temperature compensation ([`strain`] derives the core model);
//! 3. optional averaging of the torsion over neighbouring gratings (torsion is constant along
//!    an isotropic rod loaded without distributed torque, and it is the weakly observed term);
//! 4. a Kalman filter over time per grating, with outlier gating and the prediction carried
//!    through dropped gratings and NaN peaks ([`kalman`]);
//! 5. linear interpolation along the arc length to the nodes (base, gratings, the
//!    active/passive boundary, tip) and the integration of the material frames with torsion from
//!    the identity base frame ([`reconstruct::integrate_frames`]);
//! 6. the split into the passive part s_p (proximal) and the active part s_a (the distal
//!    `active_length_m`), and the energy E_b, E_t ([`energy::energy`]).
//!
//! Sign conventions are in [`strain`]; they match `endotwin_sim::fibre` (checked by a round trip
//! in the sim's tests).

pub mod energy;
pub mod kalman;
pub mod reconstruct;
pub mod strain;

use endotwin_hal::{FbgCalibration, FbgSample, FbgSampleError, Stamp};
use nalgebra::{Matrix3, Matrix4, Vector2, Vector3, Vector4};
use serde::{Deserialize, Serialize};
use thiserror::Error;

pub use energy::energy;
pub use kalman::{GratingFilter, GratingMeasurement, ProcessNoise, UpdateOutcome};
pub use reconstruct::{frame_step, integrate_frames, interp};

use crate::shape::{ElasticEnergy, ElasticModel, ShapeEstimate};

/// Parameters of the FBG shape sensor's filter and reconstruction.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FbgFilterParams {
    /// Assumed white wavelength noise of the interrogator (one standard deviation), in
    /// picometres. Must be positive (use a small value such as 0.01 for a clean fibre).
    pub wavelength_noise_pm: f64,
    /// Random-walk intensity of each curvature component, in (1/m)/sqrt(s).
    pub kappa_process_per_m_sqrt_s: f64,
    /// Random-walk intensity of the torsion, in (rad/m)/sqrt(s).
    pub tau_process_rad_per_m_sqrt_s: f64,
    /// White-noise acceleration intensity of the torsion (constant-rate model), in
    /// (rad/m)/s^1.5.
    pub tau_accel_rad_per_m_s15: f64,
    /// Outlier gate as a one-sided normal quantile (3.09 = 99.9 %), turned into a chi-square
    /// threshold for the measurement's degrees of freedom.
    pub gate_sigma: f64,
    /// Consecutive gated measurements after which a grating's filter restarts from the
    /// measurement.
    pub max_rejections: u32,
    /// Number of neighbouring gratings (odd, 1 = none) over which the torsion measurement is
    /// averaged before filtering.
    pub tau_window_gratings: usize,
    /// Samples a grating without any usable peak carries its own filter prediction; after
    /// more than this many in a row (or if it never had a measurement) its curvature and
    /// torsion are interpolated along the arc length from the nearest measured gratings.
    pub max_carry_samples: u32,
    /// Integration sub-steps per node interval.
    pub integration_substeps: usize,
    /// Time step assumed for the first sample or when stamps do not advance, in seconds.
    pub nominal_dt_s: f64,
}

impl Default for FbgFilterParams {
    fn default() -> Self {
        Self {
            wavelength_noise_pm: 1.0,
            kappa_process_per_m_sqrt_s: 5.0,
            tau_process_rad_per_m_sqrt_s: 0.05,
            tau_accel_rad_per_m_s15: 1.0,
            gate_sigma: 3.09,
            max_rejections: 5,
            tau_window_gratings: 5,
            max_carry_samples: 50,
            integration_substeps: 2,
            nominal_dt_s: 0.01,
        }
    }
}

/// Why the FBG shape sensor cannot be built or cannot use a sample.
#[derive(Debug, Clone, PartialEq, Error)]
#[non_exhaustive]
pub enum FbgError {
    /// The calibration is inconsistent (the message names the field).
    #[error("fbg shape sensor: {0}")]
    Calibration(String),
    /// A filter parameter is out of range.
    #[error("fbg shape sensor: FbgFilterParams.{field}: {reason}")]
    Params {
        /// The parameter.
        field: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// The elastic model does not describe the calibrated fibre.
    #[error("fbg shape sensor: ElasticModel.{field} = {model} but the fibre calibration says {calibration}")]
    ModelMismatch {
        /// The field of the model.
        field: &'static str,
        /// Its value in the model.
        model: f64,
        /// The calibration's value.
        calibration: f64,
    },
    /// The sample's channel layout does not fit the calibration (wrong channel count).
    #[error("fbg shape sensor: {0}")]
    Sample(#[from] FbgSampleError),
}

/// What the last update did, for telemetry.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct FbgUpdateReport {
    /// Peaks flagged invalid or not finite.
    pub unusable_peaks: usize,
    /// Gratings whose torsion could not be measured (only curvature).
    pub curvature_only: usize,
    /// Gratings with no usable measurement (prediction carried).
    pub missing: usize,
    /// Gratings whose measurement was gated as an outlier.
    pub gated: usize,
    /// Gratings whose filter restarted after repeated gating.
    pub reinitialised: usize,
    /// Gratings bridged by interpolation from their neighbours (never measured, or missing
    /// for longer than `max_carry_samples`).
    pub bridged: usize,
}

impl FbgUpdateReport {
    /// Whether anything was bridged, gated or missing.
    pub fn degraded(&self) -> bool {
        self.unusable_peaks
            + self.curvature_only
            + self.missing
            + self.gated
            + self.reinitialised
            + self.bridged
            > 0
    }
}

/// Per-grating least-squares data precomputed for the case where every core is usable.
#[derive(Debug, Clone)]
struct GratingLs {
    /// Coefficient row of each core: `y_c = a_c . [kappa1, kappa2, tau, c]`.
    rows: Vec<[f64; 4]>,
    /// Weight of each core, 1 / sigma_y^2.
    weights: Vec<f64>,
    /// Gain of each core onto `[kappa1, kappa2, tau]` with all cores usable.
    gain: Vec<Vector3<f64>>,
    /// Covariance of `[kappa1, kappa2, tau]` with all cores usable.
    cov: Matrix3<f64>,
}

/// The FBG shape sensor: calibration, elastic model and per-grating Kalman filters.
#[derive(Debug, Clone)]
pub struct FbgShapeSensor {
    cal: FbgCalibration,
    model: ElasticModel,
    params: FbgFilterParams,
    ls: Vec<GratingLs>,
    filters: Vec<GratingFilter>,
    /// Consecutive samples without any measurement, per grating.
    missing_run: Vec<u32>,
    /// Gratings interpolated from their neighbours in the last update.
    bridged: Vec<bool>,
    gates: [f64; 3],
    /// Output nodes: 0, the gratings, the active/passive boundary, the tip.
    nodes_s: Vec<f64>,
    active_start: usize,
    last_stamp: Option<Stamp>,
    last_estimate: Option<ShapeEstimate>,
    report: FbgUpdateReport,
    // Scratch buffers (no allocation in the hot loop beyond the output).
    y: Vec<f64>,
    usable: Vec<bool>,
    meas: Vec<GratingMeasurement>,
}

/// Weighted least squares for `[kappa1, kappa2, tau, c]` over the given rows, with the
/// torsion either solved (`tau_known = None`) or fixed. Returns the measurement, or `None` when
/// the usable cores do not determine it (scaled normal matrix close to singular).
fn solve_rows(
    rows: &[[f64; 4]],
    weights: &[f64],
    y: &[f64],
    use_row: &[bool],
    tau_known: Option<f64>,
) -> GratingMeasurement {
    let mut n = Matrix4::<f64>::zeros();
    let mut b = Vector4::<f64>::zeros();
    let mut count = 0usize;
    for (i, a) in rows.iter().enumerate() {
        if !use_row[i] {
            continue;
        }
        count += 1;
        let av = Vector4::from(*a);
        let yi = match tau_known {
            Some(t) => y[i] - a[2] * t,
            None => y[i],
        };
        n += av * av.transpose() * weights[i];
        b += av * (weights[i] * yi);
    }
    match tau_known {
        None => {
            if count < 4 {
                return GratingMeasurement::None;
            }
            let Some(cov) = scaled_inverse4(&n) else {
                return GratingMeasurement::None;
            };
            let x = cov * b;
            GratingMeasurement::Full {
                z: Vector3::new(x[0], x[1], x[2]),
                r: cov.fixed_view::<3, 3>(0, 0).into_owned(),
            }
        }
        Some(_) => {
            if count < 3 {
                return GratingMeasurement::None;
            }
            // Unknowns kappa1, kappa2, c (indices 0, 1, 3).
            let idx = [0usize, 1, 3];
            let n3 = Matrix3::from_fn(|r, c| n[(idx[r], idx[c])]);
            let b3 = Vector3::new(b[0], b[1], b[3]);
            let Some(cov) = scaled_inverse3(&n3) else {
                return GratingMeasurement::None;
            };
            let x = cov * b3;
            GratingMeasurement::Curvature {
                z: Vector2::new(x[0], x[1]),
                r: cov.fixed_view::<2, 2>(0, 0).into_owned(),
            }
        }
    }
}

/// Inverse of a symmetric positive matrix after scaling it to unit diagonal, refusing when
/// the scaled determinant is tiny (the data do not determine all unknowns).
fn scaled_inverse4(n: &Matrix4<f64>) -> Option<Matrix4<f64>> {
    let d = Vector4::from_fn(|i, _| {
        if n[(i, i)] > 0.0 {
            1.0 / n[(i, i)].sqrt()
        } else {
            0.0
        }
    });
    if d.iter().any(|v| *v == 0.0 || !v.is_finite()) {
        return None;
    }
    let dm = Matrix4::from_diagonal(&d);
    let ns = dm * n * dm;
    let det = ns.determinant();
    if det.is_nan() || det <= 1e-9 {
        return None;
    }
    ns.cholesky().map(|c| dm * c.inverse() * dm)
}

fn scaled_inverse3(n: &Matrix3<f64>) -> Option<Matrix3<f64>> {
    let d = Vector3::from_fn(|i, _| {
        if n[(i, i)] > 0.0 {
            1.0 / n[(i, i)].sqrt()
        } else {
            0.0
        }
    });
    if d.iter().any(|v| *v == 0.0 || !v.is_finite()) {
        return None;
    }
    let dm = Matrix3::from_diagonal(&d);
    let ns = dm * n * dm;
    let det = ns.determinant();
    if det.is_nan() || det <= 1e-9 {
        return None;
    }
    ns.cholesky().map(|c| dm * c.inverse() * dm)
}

impl FbgShapeSensor {
    /// Builds the sensor. Fails on an inconsistent calibration, out-of-range parameters, an
    /// elastic model whose lengths differ from the calibration's, or a core layout that cannot
    /// resolve curvature and torsion with all cores usable.
    pub fn new(
        cal: FbgCalibration,
        model: ElasticModel,
        params: FbgFilterParams,
    ) -> Result<Self, FbgError> {
        cal.validate().map_err(FbgError::Calibration)?;
        let pos = |field: &'static str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(FbgError::Params {
                    field,
                    reason: format!("must be positive and finite, got {v}"),
                })
            }
        };
        pos("wavelength_noise_pm", params.wavelength_noise_pm)?;
        pos(
            "kappa_process_per_m_sqrt_s",
            params.kappa_process_per_m_sqrt_s,
        )?;
        pos(
            "tau_process_rad_per_m_sqrt_s",
            params.tau_process_rad_per_m_sqrt_s,
        )?;
        pos("tau_accel_rad_per_m_s15", params.tau_accel_rad_per_m_s15)?;
        pos("gate_sigma", params.gate_sigma)?;
        pos("nominal_dt_s", params.nominal_dt_s)?;
        if params.tau_window_gratings == 0 || params.tau_window_gratings % 2 == 0 {
            return Err(FbgError::Params {
                field: "tau_window_gratings",
                reason: format!("must be odd and >= 1, got {}", params.tau_window_gratings),
            });
        }
        if params.integration_substeps == 0 {
            return Err(FbgError::Params {
                field: "integration_substeps",
                reason: "must be >= 1".into(),
            });
        }
        for (field, m, c) in [
            (
                "sensed_length_m",
                model.sensed_length_m,
                cal.sensed_length_m,
            ),
            (
                "active_length_m",
                model.active_length_m,
                cal.active_length_m,
            ),
        ] {
            let err = (m - c).abs();
            if err.is_nan() || err > 1e-9 * c.abs().max(1.0) {
                return Err(FbgError::ModelMismatch {
                    field,
                    model: m,
                    calibration: c,
                });
            }
        }
        if !cal.photoelastic.is_finite() || cal.photoelastic >= 1.0 {
            return Err(FbgError::Calibration(format!(
                "photoelastic must be finite and < 1, got {}",
                cal.photoelastic
            )));
        }
        if cal.cores[0].radius_m != 0.0 {
            return Err(FbgError::Calibration(format!(
                "cores[0] must be the central core (radius 0), got radius {} m",
                cal.cores[0].radius_m
            )));
        }
        let nc = cal.n_cores();
        let mut ls = Vec::with_capacity(cal.n_gratings());
        for (j, &s) in cal.grating_s_m.iter().enumerate() {
            let rows: Vec<[f64; 4]> = cal
                .cores
                .iter()
                .map(|c| strain::core_coefficients(c.radius_m, c.angle_rad, cal.spin_rad_per_m, s))
                .collect();
            let weights: Vec<f64> = (0..nc)
                .map(|c| {
                    let sig = strain::shift_sigma(
                        params.wavelength_noise_pm,
                        cal.base_wavelength_nm[j * nc + c],
                        cal.photoelastic,
                    );
                    1.0 / (sig * sig)
                })
                .collect();
            let mut n = Matrix4::zeros();
            for (a, w) in rows.iter().zip(&weights) {
                let av = Vector4::from(*a);
                n += av * av.transpose() * *w;
            }
            let Some(inv) = scaled_inverse4(&n) else {
                return Err(FbgError::Calibration(format!(
                    "cores: the core layout cannot resolve curvature and torsion at grating {j} (s = {s} m); a spun fibre (spin_rad_per_m != 0) with >= 3 outer cores at distinct angles is needed"
                )));
            };
            let gain = rows
                .iter()
                .zip(&weights)
                .map(|(a, w)| {
                    let g = inv * Vector4::from(*a) * *w;
                    Vector3::new(g[0], g[1], g[2])
                })
                .collect();
            ls.push(GratingLs {
                rows,
                weights,
                gain,
                cov: inv.fixed_view::<3, 3>(0, 0).into_owned(),
            });
        }
        let split = cal.sensed_length_m - cal.active_length_m;
        let mut nodes_s = Vec::with_capacity(cal.n_gratings() + 3);
        nodes_s.push(0.0);
        for &s in &cal.grating_s_m {
            if s > 0.0 && s < cal.sensed_length_m {
                nodes_s.push(s);
            }
        }
        nodes_s.push(split);
        nodes_s.push(cal.sensed_length_m);
        nodes_s.sort_by(|a, b| a.total_cmp(b));
        nodes_s.dedup_by(|a, b| (*a - *b).abs() < 1e-12);
        let active_start = nodes_s
            .iter()
            .position(|&s| s >= split - 1e-12)
            .unwrap_or(nodes_s.len() - 1);
        let gates = [
            kalman::chi2_gate(1, params.gate_sigma),
            kalman::chi2_gate(2, params.gate_sigma),
            kalman::chi2_gate(3, params.gate_sigma),
        ];
        let ng = cal.n_gratings();
        Ok(Self {
            filters: vec![GratingFilter::default(); ng],
            missing_run: vec![0; ng],
            bridged: vec![true; ng],
            ls,
            gates,
            nodes_s,
            active_start,
            last_stamp: None,
            last_estimate: None,
            report: FbgUpdateReport::default(),
            y: vec![0.0; nc],
            usable: vec![false; nc],
            meas: vec![GratingMeasurement::None; ng],
            cal,
            model,
            params,
        })
    }

    /// The calibration in use.
    pub fn calibration(&self) -> &FbgCalibration {
        &self.cal
    }

    /// The filter parameters in use.
    pub fn params(&self) -> &FbgFilterParams {
        &self.params
    }

    /// Arc lengths of the output nodes (m): 0, the gratings, the active/passive boundary, the tip.
    pub fn nodes_s(&self) -> &[f64] {
        &self.nodes_s
    }

    /// The per-grating filters (state and covariance).
    pub fn filters(&self) -> &[GratingFilter] {
        &self.filters
    }

    /// What the last update did.
    pub fn last_report(&self) -> FbgUpdateReport {
        self.report
    }

    /// The last estimate, if any.
    pub fn last_estimate(&self) -> Option<&ShapeEstimate> {
        self.last_estimate.as_ref()
    }

    /// Forgets the filter state (the next sample initialises it again).
    pub fn reset(&mut self) {
        self.filters
            .iter_mut()
            .for_each(|f| *f = GratingFilter::default());
        self.missing_run.iter_mut().for_each(|r| *r = 0);
        self.bridged.iter_mut().for_each(|b| *b = true);
        self.last_stamp = None;
        self.last_estimate = None;
    }

    /// Fuses one interrogator sample and returns the shape estimate.
    ///
    /// A wrong channel layout is an error ([`FbgError::Sample`]); invalid or NaN peaks,
    /// dropped gratings and gated outliers give an estimate flagged `degraded` in which the
    /// affected gratings carry their prediction.
    pub fn update(&mut self, sample: &FbgSample) -> Result<ShapeEstimate, FbgError> {
        self.fuse(sample)?;
        Ok(self.estimate_now(sample.stamp))
    }

    /// Fuses every sample of `samples` in order and returns the estimate after the last usable
    /// one: the same estimate as calling [`FbgShapeSensor::update`] on each (a sample that
    /// fails its layout check changes nothing), but the shape and energy (steps 5-6) are built
    /// once, not per sample. `None` when no sample was usable.
    pub fn update_all(&mut self, samples: &[FbgSample]) -> Option<ShapeEstimate> {
        let mut last = None;
        for sample in samples {
            if self.fuse(sample).is_ok() {
                last = Some(sample.stamp);
            }
        }
        last.map(|stamp| self.estimate_now(stamp))
    }

    /// Steps 1-4 of [`FbgShapeSensor::update`]: strain, least squares, torsion window and the
    /// per-grating Kalman filters.
    fn fuse(&mut self, sample: &FbgSample) -> Result<(), FbgError> {
        sample.check(&self.cal)?;
        let nc = self.cal.n_cores();
        let ng = self.cal.n_gratings();
        let dt = match self.last_stamp {
            Some(prev) if sample.stamp.t_ns > prev.t_ns => {
                (sample.stamp.t_ns - prev.t_ns) as f64 * 1e-9
            }
            _ => self.params.nominal_dt_s,
        };
        self.last_stamp = Some(sample.stamp);
        let q = ProcessNoise {
            kappa: self.params.kappa_process_per_m_sqrt_s,
            tau: self.params.tau_process_rad_per_m_sqrt_s,
            tau_accel: self.params.tau_accel_rad_per_m_s15,
        };
        let mut report = FbgUpdateReport::default();
        let spin = self.cal.spin_rad_per_m;

        // 1-2: strain and least squares per grating.
        for j in 0..ng {
            let mut all = true;
            for c in 0..nc {
                let i = j * nc + c;
                let ok = sample.usable(j, c) && self.cal.base_wavelength_nm[i] > 0.0;
                self.usable[c] = ok;
                if ok {
                    self.y[c] = strain::normalised_shift(
                        sample.wavelength_nm[i],
                        self.cal.base_wavelength_nm[i],
                        self.cal.photoelastic,
                    );
                    if !self.y[c].is_finite() {
                        self.usable[c] = false;
                    }
                }
                if !self.usable[c] {
                    all = false;
                    report.unusable_peaks += 1;
                }
            }
            let g = &self.ls[j];
            let m = if all {
                let mut z = Vector3::zeros();
                for c in 0..nc {
                    z += g.gain[c] * self.y[c];
                }
                z.z = strain::torsion_from_linear(z.z, spin);
                GratingMeasurement::Full { z, r: g.cov }
            } else {
                match solve_rows(&g.rows, &g.weights, &self.y, &self.usable, None) {
                    GratingMeasurement::None => {
                        let tau_prior = if self.filters[j].initialised {
                            self.filters[j].predicted(dt).z
                        } else {
                            0.0
                        };
                        let m =
                            solve_rows(&g.rows, &g.weights, &self.y, &self.usable, Some(tau_prior));
                        match m {
                            GratingMeasurement::Curvature { .. } => report.curvature_only += 1,
                            _ => report.missing += 1,
                        }
                        m
                    }
                    GratingMeasurement::Full { mut z, r } => {
                        z.z = strain::torsion_from_linear(z.z, spin);
                        GratingMeasurement::Full { z, r }
                    }
                    other => other,
                }
            };
            self.meas[j] = m;
        }

        // 3: torsion averaged over neighbouring gratings (full measurements only).
        let half = self.params.tau_window_gratings / 2;
        if half > 0 {
            let taus: Vec<Option<(f64, f64)>> = self
                .meas
                .iter()
                .map(|m| match m {
                    GratingMeasurement::Full { z, r } => Some((z.z, r[(2, 2)])),
                    _ => None,
                })
                .collect();
            for j in 0..ng {
                if let GratingMeasurement::Full { z, r } = &mut self.meas[j] {
                    let lo = j.saturating_sub(half);
                    let hi = (j + half).min(ng - 1);
                    let (mut sum, mut var, mut k) = (0.0, 0.0, 0usize);
                    for t in taus[lo..=hi].iter().flatten() {
                        sum += t.0;
                        var += t.1;
                        k += 1;
                    }
                    if k > 1 {
                        z.z = sum / k as f64;
                        // R keeps the single-grating variance (the mean of theirs): the
                        // windowed errors of neighbours are correlated, and the integral of the
                        // torsion along the fibre (the twist that moves the shape) is no better
                        // known after smoothing, so the temporal averaging must stay as long.
                        r[(2, 2)] = var / k as f64;
                        r[(0, 2)] = 0.0;
                        r[(1, 2)] = 0.0;
                        r[(2, 0)] = 0.0;
                        r[(2, 1)] = 0.0;
                    }
                }
            }
        }

        // 4: Kalman filter per grating.
        for j in 0..ng {
            let f = &mut self.filters[j];
            f.predict(dt, &q);
            match f.update(&self.meas[j], &self.gates, self.params.max_rejections) {
                UpdateOutcome::Accepted => {}
                UpdateOutcome::Gated => report.gated += 1,
                UpdateOutcome::Reinitialised => report.reinitialised += 1,
                UpdateOutcome::Missing => {
                    if !matches!(self.meas[j], GratingMeasurement::None) {
                        report.missing += 1;
                    }
                }
            }
        }
        // Gratings to bridge from their neighbours.
        for j in 0..ng {
            if matches!(self.meas[j], GratingMeasurement::None) {
                self.missing_run[j] = self.missing_run[j].saturating_add(1);
            } else {
                self.missing_run[j] = 0;
            }
        }
        for j in 0..ng {
            self.bridged[j] =
                !self.filters[j].initialised || self.missing_run[j] > self.params.max_carry_samples;
        }
        report.bridged = self.bridged.iter().filter(|b| **b).count();
        self.report = report;
        Ok(())
    }

    /// Steps 5-6 of [`FbgShapeSensor::update`]: fields at the nodes, frames, shape, energy,
    /// from the filters' current state, stamped `stamp`.
    fn estimate_now(&mut self, stamp: Stamp) -> ShapeEstimate {
        let (kappa_g, tau_g) = self.grating_fields(0.0);
        let mut est = self.build_estimate(stamp, &kappa_g, &tau_g, self.report.degraded());
        est.energy = self.debiased_energy(&est);
        self.last_estimate = Some(est.clone());
        est
    }

    /// The estimate's energy less the noise bias. Energy is quadratic in curvature and torsion,
    /// so an unbiased estimate x^ = x + n with error variance P reads E[x^2] = x^2 + P: the
    /// filter's own posterior variances (P_k1 + P_k2 for the curvature vector, P_tau for the
    /// torsion, per grating, interpolated to the nodes like the fields) are integrated with the
    /// same rule as the energy and subtracted, each part clamped at zero. Bridged gratings
    /// (no measurement) carry their prediction's variance.
    fn debiased_energy(&self, est: &ShapeEstimate) -> ElasticEnergy {
        let gs = &self.cal.grating_s_m;
        let var_k: Vec<f64> = self
            .filters
            .iter()
            .map(|f| (f.p[(0, 0)] + f.p[(1, 1)]).max(0.0))
            .collect();
        let var_t: Vec<f64> = self.filters.iter().map(|f| f.p[(2, 2)].max(0.0)).collect();
        if var_k.iter().chain(var_t.iter()).any(|v| !v.is_finite()) || gs.is_empty() {
            return est.energy;
        }
        let sd_k: Vec<[f64; 2]> = self
            .nodes_s
            .iter()
            .map(|&s| [interp(gs, &var_k, s).sqrt(), 0.0])
            .collect();
        let sd_t: Vec<f64> = self
            .nodes_s
            .iter()
            .map(|&s| interp(gs, &var_t, s).sqrt())
            .collect();
        let bias = energy(&sd_k, &sd_t, &self.nodes_s, &self.model);
        ElasticEnergy {
            bending_j: (est.energy.bending_j - bias.bending_j).max(0.0),
            torsion_j: (est.energy.torsion_j - bias.torsion_j).max(0.0),
        }
    }

    /// Per-grating curvature and torsion predicted `ahead_s` seconds ahead (0: the current
    /// estimate), with bridged gratings interpolated along s from the others (zero when none
    /// is measured).
    fn grating_fields(&self, ahead_s: f64) -> (Vec<[f64; 2]>, Vec<f64>) {
        let ng = self.filters.len();
        let mut good_s = Vec::with_capacity(ng);
        let mut good = Vec::with_capacity(ng);
        for j in 0..ng {
            if !self.bridged[j] {
                let v = self.filters[j].predicted(ahead_s);
                good_s.push(self.cal.grating_s_m[j]);
                good.push([v.x, v.y, v.z]);
            }
        }
        let mut kappa = Vec::with_capacity(ng);
        let mut tau = Vec::with_capacity(ng);
        let mut gi = 0;
        for j in 0..ng {
            let v = if !self.bridged[j] {
                gi += 1;
                good[gi - 1]
            } else if good.is_empty() {
                [0.0; 3]
            } else {
                interp(&good_s, &good, self.cal.grating_s_m[j])
            };
            kappa.push([v[0], v[1]]);
            tau.push(v[2]);
        }
        (kappa, tau)
    }

    /// Builds the estimate from per-grating fields: interpolation to the nodes, frames, energy.
    fn build_estimate(
        &self,
        stamp: Stamp,
        kappa_g: &[[f64; 2]],
        tau_g: &[f64],
        degraded: bool,
    ) -> ShapeEstimate {
        let gs = &self.cal.grating_s_m;
        let kappa: Vec<[f64; 2]> = self
            .nodes_s
            .iter()
            .map(|&s| interp(gs, kappa_g, s))
            .collect();
        let tau: Vec<f64> = self.nodes_s.iter().map(|&s| interp(gs, tau_g, s)).collect();
        self.estimate_from_nodes(stamp, kappa, tau, degraded)
    }

    fn estimate_from_nodes(
        &self,
        stamp: Stamp,
        kappa: Vec<[f64; 2]>,
        tau: Vec<f64>,
        degraded: bool,
    ) -> ShapeEstimate {
        let (points_m, _) = integrate_frames(
            &self.nodes_s,
            &kappa,
            &tau,
            self.params.integration_substeps,
        );
        let energy = energy(&kappa, &tau, &self.nodes_s, &self.model);
        ShapeEstimate {
            stamp,
            s_m: self.nodes_s.clone(),
            kappa,
            tau,
            points_m,
            active_start: self.active_start,
            energy,
            degraded,
        }
    }

    /// Predicts the shape `steps` samples ahead, `dt_s` apart, while the scope is inserted by
    /// `insertion_per_step_m` per step (paper eq. fbgCons2 and the text around it).
    ///
    /// Process model: each grating's Kalman state is predicted `(k + 1) dt_s` ahead
    /// ([`GratingFilter::predicted`]: curvature held, torsion at its estimated rate; see
    /// [`kalman`]). With insertion the passive part follows the leader: the field at arc
    /// length s of the passive part at step k is the predicted field at
    /// `s + (k + 1) insertion_per_step_m` (the shift matrix of eq. fbgCons2, continuous in s),
    /// fed across the active/passive boundary by the active part. The active part itself is the
    /// filter's prediction; the planner replaces it with eq. fbgCons1 (learned shape Jacobian).
    /// Each predicted estimate carries its shape and energy, and its stamp advances by `dt_s`.
    /// Returns an empty vector before the first update.
    pub fn predict(
        &self,
        steps: usize,
        dt_s: f64,
        insertion_per_step_m: f64,
    ) -> Vec<ShapeEstimate> {
        let Some(cur) = &self.last_estimate else {
            return Vec::new();
        };
        let dt = if dt_s.is_finite() && dt_s > 0.0 {
            dt_s
        } else {
            0.0
        };
        let dt_ns = Stamp::ns_from_seconds(dt);
        let delta = if insertion_per_step_m.is_finite() {
            insertion_per_step_m.max(0.0)
        } else {
            0.0
        };
        let gs = &self.cal.grating_s_m;
        let a = self.active_start;
        let mut out = Vec::with_capacity(steps);
        for k in 0..steps {
            let ahead = (k + 1) as f64;
            let (kg, tg) = self.grating_fields(ahead * dt);
            let kn: Vec<[f64; 2]> = self.nodes_s.iter().map(|&s| interp(gs, &kg, s)).collect();
            let tn: Vec<f64> = self.nodes_s.iter().map(|&s| interp(gs, &tg, s)).collect();
            let (mut kappa, mut tau) = (kn.clone(), tn.clone());
            if delta > 0.0 {
                for i in 0..a {
                    let s = self.nodes_s[i] + ahead * delta;
                    kappa[i] = interp(&self.nodes_s, &kn, s);
                    tau[i] = interp(&self.nodes_s, &tn, s);
                }
            }
            let stamp = Stamp::new(
                cur.stamp.t_ns + dt_ns * (k as u64 + 1),
                cur.stamp.seq + k as u64 + 1,
            );
            out.push(self.estimate_from_nodes(stamp, kappa, tau, cur.degraded));
        }
        out
    }
}

#[cfg(test)]
mod tests;

/// The navigator's shape seam: every FBG sample goes through [`FbgShapeSensor::update`]; a
/// sample that cannot be used at all (wrong layout) gives no estimate, and the navigator
/// carries on without shape planning for that step.
impl crate::navigator::ShapeSensor for FbgShapeSensor {
    fn update(&mut self, sample: &FbgSample) -> Option<ShapeEstimate> {
        FbgShapeSensor::update(self, sample).ok()
    }

    fn update_all(&mut self, samples: &[FbgSample]) -> Option<ShapeEstimate> {
        FbgShapeSensor::update_all(self, samples)
    }
}

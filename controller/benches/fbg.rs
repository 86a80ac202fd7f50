//! Benchmark: FBG shape reconstructions per second on one core for the default fibre
//! (central core + 3 outer cores at 35 um, 50 turns/m, 100 gratings over 1 m, 1 pm noise).
//! Prints one JSON object. Run with `cargo bench -p endotwin-controller --bench fbg`.

use std::f64::consts::TAU;
use std::hint::black_box;
use std::time::Instant;

use endotwin_controller::fbg::{FbgFilterParams, FbgShapeSensor};
use endotwin_controller::shape::ElasticModel;
use endotwin_hal::{CoreSpec, FbgCalibration, FbgSample, Stamp};

/// Deterministic normal draws (xorshift + Box-Muller); the bench needs no seeded stream.
struct Noise(u64);
impl Noise {
    fn uniform(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        ((self.0 >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }
    fn normal(&mut self) -> f64 {
        let (u1, u2) = (self.uniform(), self.uniform());
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

fn main() {
    let n_g = 100;
    let spin = std::f64::consts::TAU * 50.0;
    let mut cores = vec![CoreSpec {
        radius_m: 0.0,
        angle_rad: 0.0,
    }];
    cores.extend((0..3).map(|k| CoreSpec {
        radius_m: 35e-6,
        angle_rad: std::f64::consts::TAU * k as f64 / 3.0,
    }));
    let cal = FbgCalibration {
        cores: cores.clone(),
        grating_s_m: (0..n_g).map(|j| 0.005 + 0.01 * j as f64).collect(),
        base_wavelength_nm: vec![1530.0; 4 * n_g],
        photoelastic: 0.22,
        thermal_per_k: 6.7e-6,
        spin_rad_per_m: spin,
        sensed_length_m: 1.0,
        active_length_m: 0.12,
    };
    let model = ElasticModel {
        active_bending_stiffness_nm2: 0.02,
        shaft_bending_stiffness_nm2: 0.2,
        torsional_stiffness_nm2: 0.1,
        active_length_m: 0.12,
        sensed_length_m: 1.0,
    };
    let mut sensor = match FbgShapeSensor::new(cal.clone(), model, FbgFilterParams::default()) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("{e}");
            std::process::exit(1);
        }
    };
    // A set of noisy samples of a 3-D shape (precomputed so only the reconstruction is timed).
    let mut noise = Noise(0x9e37_79b9_7f4a_7c15);
    let samples: Vec<FbgSample> = (0..64u64)
        .map(|k| {
            let mut w = Vec::with_capacity(4 * n_g);
            for &s in &cal.grating_s_m {
                let (k1, k2, tau) = (3.0 * (TAU * s).sin(), 1.5 * (2.0 * TAU * s).sin(), 1.0);
                for c in &cores {
                    let th = c.angle_rad + spin * s;
                    let r = c.radius_m;
                    let eps = r * (k1 * th.sin() - k2 * th.cos()) + r * r * spin * tau;
                    w.push(1530.0 * (1.0 + 0.78 * eps) + 1e-3 * noise.normal());
                }
            }
            FbgSample {
                stamp: Stamp::new(k * 10_000_000, k),
                n_cores: 4,
                n_gratings: n_g,
                valid: vec![true; 4 * n_g],
                wavelength_nm: w,
            }
        })
        .collect();
    // Warm up, then time.
    let mut stamp_ns = 0u64;
    let mut run = |n: usize, sensor: &mut FbgShapeSensor| {
        for i in 0..n {
            let mut s = samples[i % samples.len()].clone();
            stamp_ns += 1_000_000;
            s.stamp = Stamp::new(stamp_ns, i as u64);
            black_box(
                sensor
                    .update(black_box(&s))
                    .map(|e| e.points_m.len())
                    .unwrap_or(0),
            );
        }
    };
    run(2_000, &mut sensor);
    let n = 50_000;
    let t0 = Instant::now();
    run(n, &mut sensor);
    let dt = t0.elapsed().as_secs_f64();
    let t1 = Instant::now();
    let m = 2_000;
    for _ in 0..m {
        black_box(sensor.predict(black_box(10), 0.01, 0.001).len());
    }
    let dp = t1.elapsed().as_secs_f64();
    let rate = n as f64 / dt;
    println!(
        "{{\"bench\":\"fbg_reconstruction\",\"cores\":4,\"gratings\":{n_g},\"updates\":{n},\"reconstructions_per_s\":{rate:.1},\"us_per_reconstruction\":{:.2},\"predict_10_steps_us\":{:.2},\"goal_per_s\":5000,\"meets_goal\":{}}}",
        dt / n as f64 * 1e6,
        dp / m as f64 * 1e6,
        rate >= 5000.0
    );
}

//! A trial's time series read back from its trace (the Fig. 7 columns): what the benchmark
//! ([`crate::experiment`]) collects and the plots ([`crate::plots`]) draw.

use anyhow::Result;
use serde::Serialize;

/// Time series of one trial for the Fig. 7 plots (every step).
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Series {
    /// Simulated time, s.
    pub t_s: Vec<f64>,
    /// Image tracking error ||e|| in mm on the sensor (NaN while no feature).
    pub e_mm: Vec<f64>,
    /// Shape-flow prediction error |sdot~_a| in 1/(m s) (NaN when no new shape).
    pub shape_flow_error: Vec<f64>,
    /// True bending energy, J.
    pub bending_j: Vec<f64>,
    /// True torsion energy, J.
    pub torsion_j: Vec<f64>,
}

impl Series {
    /// Reads the columns from a run's trace (CSV with [`crate::twin_run::TRACE_HEADER`]).
    /// `half_width_px` converts pixel errors to normalised units; `mm_per_unit` to mm.
    pub fn from_trace(trace: &str, half_width_px: f64, mm_per_unit: f64) -> Result<Series> {
        let (header, lines) = crate::trace::TraceHeader::split(trace)?;
        let col = |name: &str| header.col(name);
        let (ct, ceu, cev, csf, cb, ctr) = (
            col("t_ns")?,
            col("e_u_px")?,
            col("e_v_px")?,
            col("shape_flow_error")?,
            col("bending_j")?,
            col("torsion_j")?,
        );
        let mut s = Series::default();
        let num = |f: &[&str], i: usize| {
            f.get(i)
                .and_then(|v| v.parse::<f64>().ok())
                .unwrap_or(f64::NAN)
        };
        for line in lines {
            let f: Vec<&str> = line.split(',').collect();
            s.t_s.push(num(&f, ct) * 1e-9);
            let e = num(&f, ceu).hypot(num(&f, cev));
            s.e_mm.push(e / half_width_px * mm_per_unit);
            s.shape_flow_error.push(num(&f, csf));
            s.bending_j.push(num(&f, cb));
            s.torsion_j.push(num(&f, ctr));
        }
        Ok(s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn series_reads_the_trace_columns() {
        let header = crate::twin_run::TRACE_HEADER;
        let n = header.split(',').count();
        let col = |name: &str| header.split(',').position(|h| h == name).unwrap();
        let mut row = vec![String::new(); n];
        row[col("t_ns")] = "500000000".into();
        row[col("e_u_px")] = "3".into();
        row[col("e_v_px")] = "4".into();
        row[col("bending_j")] = "0.01".into();
        row[col("torsion_j")] = "0.002".into();
        let trace = format!("{header}\n{}\n", row.join(","));
        let s = Series::from_trace(&trace, 64.0, 1.2).unwrap();
        assert_eq!(s.t_s, vec![0.5]);
        assert!((s.e_mm[0] - 5.0 / 64.0 * 1.2).abs() < 1e-12);
        assert!(s.shape_flow_error[0].is_nan());
        assert_eq!((s.bending_j[0], s.torsion_j[0]), (0.01, 0.002));
        assert!(Series::from_trace("a,b\n1,2\n", 64.0, 1.2).is_err());
    }
}
